# Hand-written stubs for the compiled module; kept honest by mypy.stubtest.
from typing import Any, TypeAlias, final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "World",
    "__version__",
    "align",
    "align_affine",
    "align_pair",
    "det",
    "eigh",
    "factors_gradient",
    "frame_fallbacks",
    "grid_clusters",
    "icp",
    "inv",
    "num_threads",
    "pair_fallbacks",
    "pair_moments",
    "polar",
    "polar_gradient",
    "rmsd",
    "rmsd_gradient",
    "rmsd_matrix",
    "rmsd_pair",
    "set_num_threads",
    "simd_level",
    "superpose",
    "svd",
    "transform",
    "voxel_centroids",
]

__version__: str

def svd(
    a: NDArray[np.floating],
    rotations: bool,
    out: tuple[NDArray[np.floating], ...] | None = None,
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating]]: ...
def eigh(
    a: NDArray[np.floating], out: tuple[NDArray[np.floating], ...] | None = None
) -> tuple[NDArray[np.floating], NDArray[np.floating]]: ...
def polar(
    a: NDArray[np.floating], out: tuple[NDArray[np.floating], ...] | None = None
) -> tuple[NDArray[np.floating], NDArray[np.floating]]: ...
def det(a: NDArray[np.floating]) -> NDArray[np.floating]: ...
def inv(a: NDArray[np.floating]) -> NDArray[np.floating]: ...

#: rotation, translation, scale, rmsd and rank of a batch's alignments.
_Alignments: TypeAlias = tuple[
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.int64],
]

def align(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    scale: bool,
    reflection: bool,
) -> _Alignments: ...
def align_pair(
    source: object,
    target: object,
    scale: bool,
    reflection: bool,
) -> (
    tuple[
        NDArray[np.floating],
        NDArray[np.floating],
        NDArray[np.floating],
        NDArray[np.floating],
        NDArray[np.int64],
    ]
    | None
): ...
def rmsd_pair(source: object, target: object, superpose: bool) -> NDArray[np.floating] | None: ...
def rmsd(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    superpose: bool,
) -> NDArray[np.floating]: ...
def icp(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    normals: NDArray[np.floating] | None,
    init: tuple[NDArray[np.float64], NDArray[np.float64], float] | None,
    rotations: NDArray[np.float64] | None,
    starts: int,
    method: str,
    scale: bool,
    max_distance: float | None,
    kernel: str | None,
    max_iterations: int,
    tolerance: float,
    progress: Any = None,
) -> tuple[
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.floating],
    NDArray[np.int64],
    int,
    int,
    bool,
    str,
    int,
    NDArray[np.floating],
]: ...
def align_affine(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating], NDArray[np.int64]]: ...

@final
class World:
    def __new__(
        cls,
        dim: int,
        gravity: list[float] | None = None,
        ground: float | None = None,
        walls: tuple[list[float], list[float]] | None = None,
        restitution: float = 0.0,
        friction: float = 0.0,
        contact_radius: float | None = None,
    ) -> World: ...
    @property
    def dim(self) -> int: ...
    def __len__(self) -> int: ...
    def add_body(
        self,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64] | None,
        masses: NDArray[np.float64] | None,
        clusters: tuple[NDArray[np.int64], NDArray[np.int64]] | None,
        mode: str,
        beta: float,
        stiffness: float,
        rotation: str,
        iterations: int,
        plasticity: tuple[float, float, float] | None,
        damping: float,
    ) -> int: ...
    def step(self, h: float, n: int = 1) -> None: ...
    def body_range(self, b: int) -> tuple[int, int]: ...
    def positions(self) -> NDArray[np.float64]: ...
    def velocities(self) -> NDArray[np.float64]: ...
    def set_positions(self, x: NDArray[np.float64]) -> None: ...
    def set_velocities(self, v: NDArray[np.float64]) -> None: ...
    def set_pinned(self, indices: list[int], pinned: bool) -> None: ...
    def set_force(self, indices: list[int], force: list[float], drag: float) -> None: ...
    def goal_positions(self, h: float) -> NDArray[np.float64]: ...
    def plastic_deformations(self) -> NDArray[np.float64]: ...
    def metrics(self, h: float) -> dict[str, Any]: ...

def grid_clusters(positions: NDArray[np.float64], cell: float) -> list[list[int]]: ...
def num_threads() -> int: ...
def set_num_threads(n: int) -> None: ...
def simd_level() -> str: ...
def frame_fallbacks() -> int: ...
def pair_fallbacks() -> int: ...
def voxel_centroids(
    points: NDArray[np.floating], voxel: float, origin: list[float]
) -> tuple[NDArray[np.float64], NDArray[np.uint64]]: ...
def rmsd_matrix(
    a: NDArray[np.float32],
    b: NDArray[np.float32] | None,
    weights: NDArray[np.float32] | None,
    layout: str,
    out: NDArray[np.float32],
    progress: Any = None,
) -> None: ...
def transform(
    dst: NDArray[np.floating],
    linear: NDArray[np.floating],
    translation: NDArray[np.floating],
    src: NDArray[np.floating] | None = None,
) -> None: ...
def factors_gradient(
    factors: list[NDArray[np.floating]],
    grads: list[NDArray[np.floating] | None],
    out: NDArray[np.floating],
) -> None: ...
def pair_moments(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    out: NDArray[np.float64],
) -> None: ...
def polar_gradient(
    a: NDArray[np.floating],
    grad_rotation: NDArray[np.floating] | None,
    grad_stretch: NDArray[np.floating] | None,
    out: NDArray[np.floating],
) -> None: ...
def rmsd_gradient(
    source: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    linear: NDArray[np.floating],
    rmsd: NDArray[np.floating],
    upstream: NDArray[np.floating],
    grad_source: NDArray[np.floating] | None = None,
    grad_target: NDArray[np.floating] | None = None,
    grad_weights: NDArray[np.floating] | None = None,
    align: NDArray[np.float64] | None = None,
) -> None: ...
def superpose(
    dst: NDArray[np.floating],
    target: NDArray[np.floating],
    weights: NDArray[np.floating] | None,
    scale: bool,
    src: NDArray[np.floating] | None = None,
) -> _Alignments: ...
