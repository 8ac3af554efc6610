# Hand-written stubs for the compiled module; kept honest by mypy.stubtest.
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "__version__",
    "align",
    "align_affine",
    "det",
    "eigh",
    "inv",
    "polar",
    "rmsd",
    "svd",
]

__version__: str

def svd(
    a: NDArray[np.floating], rotations: bool
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating]]: ...
def eigh(a: NDArray[np.floating]) -> tuple[NDArray[np.floating], NDArray[np.floating]]: ...
def polar(a: NDArray[np.floating]) -> tuple[NDArray[np.floating], NDArray[np.floating]]: ...
def det(a: NDArray[np.floating]) -> NDArray[np.floating]: ...
def inv(a: NDArray[np.floating]) -> NDArray[np.floating]: ...
def align(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    scale: bool,
    reflection: bool,
) -> tuple[
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.int64],
]: ...
def rmsd(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    superpose: bool,
) -> NDArray[np.floating]: ...
def align_affine(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating], NDArray[np.int64]]: ...
