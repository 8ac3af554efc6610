"""Meshless deformable bodies by shape matching (Müller et al. 2005), 2D and 3D.

Build :class:`Body` objects (from points, a filled polygon, a voxelised box or shape), add
them to a :class:`World`, and :meth:`World.step`. Each step matches every cluster's rest shape
onto the particles' current positions, pulls the particles toward the goal positions of the
best rigid, linear or quadratic motion, and integrates; see ``shapematch/src/sim`` in the
Rust crate for the equations. The state is kept in float64 whatever ``dtype`` the arrays are
returned in.

Examples
--------
>>> import numpy as np
>>> from shapematch.sim import Body, World
>>> world = World(2, gravity=(0.0, -9.81), ground=0.0)
>>> square = Body.from_box((0.0, 0.5), (0.3, 0.8), spacing=0.05, stiffness=0.5)
>>> _ = world.add(square)
>>> world.step(1 / 120, n=240)
>>> bool(world.positions[:, 1].min() >= 0.0)
True
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core

__all__ = ["MODES", "Body", "World", "grid_clusters"]

MODES = ("rigid", "linear", "quadratic")


def grid_clusters(points: ArrayLike, cell: float) -> list[list[int]]:
    """Overlapping clusters as in the paper: for every occupied cell of a grid of spacing
    ``cell``, the particles of the 2×2(×2) block of cells starting there."""
    return _core.grid_clusters(np.ascontiguousarray(points, dtype=np.float64), float(cell))


@dataclass(frozen=True)
class Body:
    """A deformable body: particles, their clusters and material.

    Attributes
    ----------
    positions : (n, d)
        Rest positions (also the initial positions).
    velocities : (n, d), optional
        Initial velocities (default zero).
    masses : (n,), optional
        Positive masses (default 1).
    clusters : list of index lists, optional
        Overlapping regions matched on their own (default: one cluster of all particles).
    mode : {"rigid", "linear", "quadratic"}
    beta : float
        Weight of the linear/quadratic fit against the rotation, in [0, 1].
    stiffness : float
        α in [0, 1]: the fraction of the way to the goals covered per step.
    rotation : {"polar", "warm"}
        Exact polar decomposition, or Müller et al. 2016's warm-started iterations.
    iterations : int
        Iterations per step for ``rotation="warm"``.
    plasticity : (yield, creep, max), optional
        Plastic flow parameters (c_yield, c_creep in 1/s, c_max). The flow per step is the
        fraction ``min(h·c_creep, 1)`` of the elastic stretch (at most all of it), and a flow
        that would raise the body's shape-matching energy is not taken (plastic flow
        dissipates).
    damping : float
        k in [0, 1] (Müller et al. 2007, §3.5): every step removes the fraction k of each
        particle's velocity that departs from the body's rigid motion; linear and angular
        momentum are unchanged. 0 (the default) keeps every oscillation.
    """

    positions: NDArray[np.float64]
    velocities: NDArray[np.float64] | None = None
    masses: NDArray[np.float64] | None = None
    clusters: list[list[int]] | None = None
    mode: str = "rigid"
    beta: float = 0.5
    stiffness: float = 1.0
    rotation: str = "polar"
    iterations: int = 10
    plasticity: tuple[float, float, float] | None = None
    damping: float = 0.0

    def __post_init__(self) -> None:
        p = np.ascontiguousarray(self.positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) == 0:
            raise ValueError(f"positions must have shape (n, 2) or (n, 3), got {p.shape}")
        object.__setattr__(self, "positions", p)
        for name, shape in (("velocities", p.shape), ("masses", p.shape[:1])):
            value = getattr(self, name)
            if value is None:
                continue
            a = np.ascontiguousarray(value, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])

    @classmethod
    def from_points(cls, points: ArrayLike, **material) -> Body:
        """A body with a particle at each point."""
        return cls(np.asarray(points, dtype=np.float64), **material)

    @classmethod
    def from_polygon(cls, polygon: ArrayLike, spacing: float, **material) -> Body:
        """A 2D body filling a closed polygon ``(m, 2)`` with particles on a square grid."""
        poly = np.asarray(polygon, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
            raise ValueError(f"polygon must have shape (m >= 3, 2), got {poly.shape}")
        lo, hi = poly.min(0), poly.max(0)
        xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
        ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        inside = _inside_polygon(grid, poly)
        if not inside.any():
            raise ValueError("the polygon contains no grid point; use a smaller spacing")
        return cls(grid[inside], **material)

    @classmethod
    def from_box(
        cls, lower: Sequence[float], upper: Sequence[float], spacing: float, **material
    ) -> Body:
        """A box (2D or 3D, by the length of ``lower``) of particles on a regular grid."""
        return cls.from_shape(
            lambda p: np.ones(len(p), dtype=bool), lower, upper, spacing, **material
        )

    @classmethod
    def from_shape(
        cls,
        inside: Callable[[np.ndarray], np.ndarray],
        lower: Sequence[float],
        upper: Sequence[float],
        spacing: float,
        **material,
    ) -> Body:
        """A voxelised shape: the grid points in the box ``[lower, upper]`` for which
        ``inside(points)`` is true."""
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if lo.shape != hi.shape or lo.size not in (2, 3) or np.any(hi < lo) or spacing <= 0:
            raise ValueError("lower and upper must be 2 or 3 coordinates with lower <= upper")
        axes = [np.arange(a, b + spacing / 2, spacing) for a, b in zip(lo, hi)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, lo.size)
        keep = np.asarray(inside(grid), dtype=bool)
        if not keep.any():
            raise ValueError("the shape contains no grid point")
        return cls(grid[keep], **material)

    def with_grid_clusters(self, cell: float) -> Body:
        """The same body with overlapping grid clusters of spacing ``cell``."""
        return replace(self, clusters=grid_clusters(self.positions, cell))

    def moved(self, offset: Sequence[float], angle: float = 0.0) -> Body:
        """The body turned by ``angle`` (radians, about its centre; 2D or about z in 3D)
        and moved by ``offset``: new rest and initial positions."""
        p = self.positions
        c = p.mean(0)
        s, co = np.sin(angle), np.cos(angle)
        r = np.eye(self.dim)
        r[:2, :2] = [[co, -s], [s, co]]
        return replace(self, positions=(p - c) @ r.T + c + np.asarray(offset, dtype=np.float64))


def _inside_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points and edges."""
    x, y = points[:, :1], points[:, 1:]
    a, b = poly, np.roll(poly, -1, axis=0)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.count_nonzero(crosses & (x < xint), axis=1) % 2 == 1


class World:
    """Bodies stepped together, with gravity, a ground plane, box walls and contacts.

    Parameters
    ----------
    dim : {2, 3}
    gravity : sequence of d finite floats, optional
    ground : float, optional
        Height of the ground plane ``y = ground`` (finite).
    walls : (lower, upper), optional
        Box walls, finite, with ``lower < upper``.
    restitution, friction : float
        In [0, 1]: on wall contact, the fraction of the speed of approach (at the start of
        the step) kept, reversed, and of the tangential velocity removed (a particle resting
        on a wall does not bounce); ``friction`` also removes that fraction of the relative
        tangential velocity of two bodies' particles in contact, per step.
    contact_radius : float, optional
        Particle radius for contacts between bodies (off when None); positive, with
        ``2 * contact_radius`` finite.
    dtype : float32 or float64
        The dtype of the arrays returned; the state is float64.

    Every setting is checked here: a bad one raises ``ValueError`` naming it.
    """

    def __init__(
        self,
        dim: int,
        *,
        gravity: Sequence[float] | None = None,
        ground: float | None = None,
        walls: tuple[Sequence[float], Sequence[float]] | None = None,
        restitution: float = 0.0,
        friction: float = 0.0,
        contact_radius: float | None = None,
        dtype: type = np.float64,
    ) -> None:
        if np.dtype(dtype) not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise TypeError(f"dtype must be float32 or float64, got {np.dtype(dtype)}")
        self._dtype = np.dtype(dtype)
        self._gravity = np.zeros(dim) if gravity is None else np.array(gravity, dtype=float)
        w = None if walls is None else (list(map(float, walls[0])), list(map(float, walls[1])))
        self._w = _core.World(
            dim,
            None if gravity is None else list(map(float, gravity)),
            ground,
            w,
            restitution,
            friction,
            contact_radius,
        )
        self.bodies: list[Body] = []
        self._masses = np.zeros(0)
        self._forces = np.zeros((0, dim))

    @property
    def dim(self) -> int:
        return self._w.dim

    def __len__(self) -> int:
        return len(self._w)

    def add(self, body: Body) -> int:
        """Add a body; returns its index. Its particles follow those already present."""
        if body.dim != self.dim:
            raise ValueError(f"a {body.dim}D body cannot join a {self.dim}D world")
        vel = None
        if body.velocities is not None:
            vel = np.ascontiguousarray(body.velocities, dtype=np.float64)
        masses = None if body.masses is None else [float(m) for m in np.ravel(body.masses)]
        index = self._w.add_body(
            body.positions,
            vel,
            masses,
            body.clusters,
            body.mode,
            float(body.beta),
            float(body.stiffness),
            body.rotation,
            int(body.iterations),
            body.plasticity,
            float(body.damping),
        )
        self.bodies.append(body)
        n = len(body.positions)
        m = np.ones(n) if body.masses is None else np.ravel(body.masses).astype(float)
        self._masses = np.concatenate([self._masses, m])
        self._forces = np.vstack([self._forces, np.zeros((n, self.dim))])
        return index

    def step(self, h: float, n: int = 1) -> None:
        """Advance ``n`` steps of length ``h`` (the GIL is released meanwhile).

        ``h`` must be a positive, finite, normal float (``ValueError`` naming ``h``). Ctrl-C
        raises ``KeyboardInterrupt`` between two steps, with the world as the last whole step
        left it. A step that would overflow a position or velocity raises ``OverflowError``
        and leaves them as they were."""
        self._w.step(float(h), int(n))

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a if self._dtype == np.float64 else a.astype(self._dtype)

    @property
    def positions(self) -> np.ndarray:
        """All particle positions ``(n, d)``, body after body (a fresh array)."""
        return self._out(self._w.positions())

    @positions.setter
    def positions(self, x: ArrayLike) -> None:
        self._w.set_positions(np.ascontiguousarray(x, dtype=np.float64))

    @property
    def velocities(self) -> np.ndarray:
        """All particle velocities ``(n, d)``."""
        return self._out(self._w.velocities())

    @velocities.setter
    def velocities(self, v: ArrayLike) -> None:
        self._w.set_velocities(np.ascontiguousarray(v, dtype=np.float64))

    def body_slice(self, b: int) -> slice:
        """The rows of body ``b`` in :attr:`positions`."""
        first, count = self._w.body_range(b)
        return slice(first, first + count)

    def pin(self, indices: Sequence[int] | np.ndarray, pinned: bool = True) -> None:
        """Fix particles in place (or release them)."""
        self._w.set_pinned([int(i) for i in np.ravel(indices)], pinned)

    def pull(
        self, indices: Sequence[int] | np.ndarray, force: Sequence[float], drag: float = 0.0
    ) -> None:
        """Apply a constant force and a drag ``−drag·v`` to particles (zero force to stop).

        The force must be finite and the drag non-negative and finite (``ValueError`` naming
        them); drag is integrated implicitly, so it only removes energy."""
        idx = [int(i) for i in np.ravel(indices)]
        self._w.set_force(idx, list(map(float, force)), float(drag))
        self._forces[idx] = force

    @property
    def masses(self) -> np.ndarray:
        """The particle masses ``(n,)``, body after body (a copy)."""
        return self._masses.copy()

    @property
    def forces(self) -> np.ndarray:
        """The constant forces of :meth:`pull` on every particle ``(n, d)`` (a copy)."""
        return self._forces.copy()

    @property
    def gravity(self) -> np.ndarray:
        """The gravity vector ``(d,)`` (a copy)."""
        return self._gravity.copy()

    def energy(self, h: float) -> float:
        """Mechanical energy: kinetic, shape-matching (see :meth:`metrics`) and gravity's
        potential ``−Σ m g·x``. Shape matching conserves it, up to the swing of the
        symplectic Euler step (``tests/test_sim_energy.py``); walls, contacts, drag, damping
        and plastic flow only remove it."""
        x, v, m = self._w.positions(), self._w.velocities(), self._masses
        kinetic = 0.5 * float(m @ (v * v).sum(1))
        return kinetic + self._w.metrics(float(h))["potential"] - float(m @ (x @ self._gravity))

    def goal_positions(self, h: float) -> np.ndarray:
        """The combined goal of every particle for the current state."""
        return self._out(self._w.goal_positions(float(h)))

    def plastic_deformations(self) -> np.ndarray:
        """``S_p`` of every cluster, ``(clusters, d, d)``."""
        return self._w.plastic_deformations()

    def metrics(self, h: float) -> dict[str, Any]:
        """Kinetic and shape-matching energy, linear and angular momentum, largest speed.

        ``potential`` is ``Σ_c Σ_i (α/2h²) w_i ‖g_ci − x_i‖²`` over clusters c with split masses
        w_i and goals g_ci: the energy whose gradient a step follows. Gravity's potential is
        not included."""
        return self._w.metrics(float(h))
