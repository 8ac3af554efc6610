"""shapematch: fast, accurate small-matrix SVD and shape matching for 2D and 3D.

The decompositions work on stacks of 2x2 or 3x3 matrices of shape ``(..., n, n)``; float32
stays float32, float64 stays float64, and other real dtypes become float64.
"""

from shapematch._align import AffineAlignment, Alignment, align, align_affine, rmsd
from shapematch._core import __version__, num_threads, set_num_threads, simd_level
from shapematch._icp import Registration, icp
from shapematch._linalg import (
    EighResult,
    PolarResult,
    SVDResult,
    det,
    eigh,
    inv,
    polar,
    svd,
)
from shapematch._pointsets import (
    AnisotropyResult,
    PrincipalAxes,
    anisotropy,
    covariance,
    principal_axes,
)
from shapematch._procrustes import ProcrustesResult, procrustes
from shapematch._reorder import Reordering, reorder
from shapematch._rmsd_matrix import rmsd_matrix
from shapematch._shape_space import procrustes_distance, procrustes_tangent
from shapematch._trajectory import (
    AverageStructure,
    Superposition,
    average_structure,
    rmsf,
    superpose,
)
from shapematch._voxels import downsample

__all__ = [
    "AffineAlignment",
    "Alignment",
    "AnisotropyResult",
    "AverageStructure",
    "EighResult",
    "PolarResult",
    "PrincipalAxes",
    "ProcrustesResult",
    "Registration",
    "Reordering",
    "SVDResult",
    "Superposition",
    "__version__",
    "align",
    "align_affine",
    "anisotropy",
    "average_structure",
    "covariance",
    "det",
    "downsample",
    "eigh",
    "icp",
    "inv",
    "num_threads",
    "polar",
    "principal_axes",
    "procrustes",
    "procrustes_distance",
    "procrustes_tangent",
    "reorder",
    "rmsd",
    "rmsd_matrix",
    "rmsf",
    "set_num_threads",
    "simd_level",
    "superpose",
    "svd",
]
