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
from itertools import chain
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._validate import choice, count, flag, real_array

__all__ = ["MAX_ITERATIONS", "MODES", "Body", "World", "grid_clusters"]

MODES = ("rigid", "linear", "quadratic")
#: The most warm-start iterations per step (each costs about a tenth of an exact polar
#: decomposition; far more than the few that converge it would stall every step).
MAX_ITERATIONS = 1000
#: The most steps of one :meth:`World.step` call (the core counts them in 64 bits).
_MAX_STEPS = 2**63 - 1


def _real(value: Any, name: str) -> float:
    """A real number (``TypeError`` for complex or non-numeric, ``ValueError`` for an array);
    its range is checked by the core, which names it too."""
    if isinstance(value, int) and not isinstance(value, bool):
        try:  # any Python int, however large (NumPy would make 2**64 an object array)
            return float(value)
        except OverflowError:
            raise ValueError(f"{name} is out of the float range, got {value}") from None
    a = real_array(value, name)
    if a.shape != ():
        raise ValueError(f"{name} must be a number, got shape {a.shape}")
    return float(a)


def _reals(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """A float64 C-contiguous array of ``shape`` (``None``: any length). Finiteness and
    ranges are the core's to check (it names the particle, the mass, the setting)."""
    a = real_array(value, name).astype(np.float64, copy=False)
    if a.ndim != len(shape) or any(k is not None and k != j for k, j in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if k is None else str(k) for k in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return np.ascontiguousarray(a)


def _integer(value: object, name: str, lo: int, hi: int) -> int:
    """An integer in ``[lo, hi]`` (anything with ``__index__``, not a bool: 1.5 is no count)."""
    i = count(value, name, lo)
    if i > hi:
        raise ValueError(f"{name} must be at most {hi}, got {i}")
    return i


def _indices(values: object, name: str, n: int, what: str = "particle") -> list[int]:
    """Integer indices, each in ``[0, n)`` (negative ones are refused, not counted from the
    end: a world's particles are named by their row)."""
    a = np.asarray(values)
    if a.size == 0:
        return []
    if a.dtype.kind not in "iu":
        raise TypeError(f"{name} must be integer indices, got dtype {a.dtype}")
    flat = a.ravel()
    bad = flat[(flat < 0) | (flat >= n)]
    if len(bad):
        raise ValueError(f"{name}: no {what} {bad[0]} (there are {n})")
    return [int(i) for i in flat]


def grid_clusters(points: ArrayLike, cell: float) -> list[list[int]]:
    """Overlapping clusters as in the paper: for every occupied cell of a grid of spacing
    ``cell``, the particles of the 2×2(×2) block of cells starting there.

    Clusters of at most d particles (which leave the fit undetermined) are dropped; the
    particles that then belong to no cluster form one cluster of their own.

    Parameters
    ----------
    points : array_like, shape (n, d), d in {2, 3}
        The particles' rest positions (finite).
    cell : float
        The grid spacing (positive).

    Returns
    -------
    list of list of int
        The clusters, each a list of particle indices; together they cover every particle.

    Examples
    --------
    >>> import numpy as np
    >>> from shapematch.sim import grid_clusters
    >>> row = np.column_stack([np.arange(4.0), np.zeros(4)])
    >>> grid_clusters(row, 1.5)  # [2, 3] and [3] are too small: 3 joins a cluster alone
    [[0, 1, 2], [3]]
    """
    p = _reals(points, "points", (None, None))
    if p.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite (a NaN falls in no grid cell)")
    return _core.grid_clusters(p, _spacing(cell, "cell"))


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
        Overlapping regions matched on their own: non-empty lists of particle indices
        ``0 ≤ i < n`` that cover every particle (default ``None``: one cluster of all
        particles; an empty list is refused).
    mode : {"rigid", "linear", "quadratic"}
    beta : float
        Weight of the linear/quadratic fit against the rotation, in [0, 1].
    stiffness : float
        α in [0, 1]: the fraction of the way to the goals covered per step.
    rotation : {"polar", "warm"}
        Exact polar decomposition, or Müller et al. 2016's warm-started iterations.
    iterations : int
        Iterations per step for ``rotation="warm"``, 1 to :data:`MAX_ITERATIONS`.
    plasticity : (yield, creep, max), optional
        Plastic flow parameters (c_yield, c_creep in 1/s, c_max). The flow per step is the
        fraction ``min(h·c_creep, 1)`` of the elastic stretch (at most all of it), and a flow
        that would raise the body's shape-matching energy is not taken (plastic flow
        dissipates).
    damping : float
        k in [0, 1] (Müller et al. 2007, §3.5): every step removes the fraction k of each
        particle's velocity that departs from the body's rigid motion; linear and angular
        momentum are unchanged. 0 (the default) keeps every oscillation.

    Every setting is checked here, when the body is made: a bad value raises ``ValueError``
    naming it (``TypeError`` for a value of the wrong type: a string, a complex number, a
    float where an integer is needed); the ranges of the floats are checked by
    :meth:`World.add`, which names them too.

    Examples
    --------
    >>> from shapematch.sim import Body
    >>> square = Body.from_box((0.0, 0.0), (0.3, 0.3), 0.1, mode="quadratic")
    >>> square.dim, len(square.positions)
    (2, 16)
    >>> len(square.with_grid_clusters(0.2).clusters)
    4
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
        p = _positions(self.positions, "positions")
        object.__setattr__(self, "positions", p)
        for name, shape in (("velocities", p.shape), ("masses", p.shape[:1])):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _reals(value, name, shape))
        if self.clusters is not None:
            if isinstance(self.clusters, np.ndarray) or not isinstance(self.clusters, Sequence):
                raise TypeError(f"clusters must be a list of index lists, got {self.clusters!r}")
            if len(self.clusters) == 0:
                raise ValueError(
                    "clusters must be None (one cluster of all particles) or list "
                    "at least one cluster, got []"
                )
            checked = [_indices(c, f"clusters[{k}]", len(p)) for k, c in enumerate(self.clusters)]
            object.__setattr__(self, "clusters", checked)
        choice(self.mode, "mode", MODES)
        choice(self.rotation, "rotation", ("polar", "warm"))
        for name in ("beta", "stiffness", "damping"):
            object.__setattr__(self, name, _real(getattr(self, name), name))
        object.__setattr__(
            self, "iterations", _integer(self.iterations, "iterations", 1, MAX_ITERATIONS)
        )
        if self.plasticity is not None:
            plastic = _reals(self.plasticity, "plasticity", (3,))
            object.__setattr__(self, "plasticity", tuple(float(c) for c in plastic))

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])

    @classmethod
    def from_points(cls, points: ArrayLike, **material) -> Body:
        """A body with a particle at each point."""
        return cls(np.asarray(points), **material)

    @classmethod
    def from_polygon(cls, polygon: ArrayLike, spacing: float, **material) -> Body:
        """A 2D body filling a closed polygon ``(m, 2)`` with particles on a square grid."""
        poly = _reals(polygon, "polygon", (None, 2))
        spacing = _spacing(spacing)
        if len(poly) < 3 or not np.isfinite(poly).all():
            raise ValueError(f"polygon must be m >= 3 finite points (m, 2), got {poly.shape}")
        lo, hi = poly.min(0), poly.max(0)
        xs, ys = _grid_axes(lo + spacing / 2, hi - spacing / 2, spacing, "polygon and spacing")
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
        lo, hi = real_array(lower, "lower"), real_array(upper, "upper")
        spacing = _spacing(spacing)
        if lo.shape != hi.shape or lo.shape not in ((2,), (3,)) or not (lo <= hi).all():
            raise ValueError("lower and upper must be 2 or 3 coordinates with lower <= upper")
        if not np.isfinite([lo, hi]).all():
            raise ValueError("lower and upper must be finite")
        axes = _grid_axes(lo, hi, spacing, "lower, upper and spacing")
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, lo.size)
        if not callable(inside):
            raise TypeError(f"inside must be a function of points, got {type(inside).__name__}")
        keep = np.asarray(inside(grid))
        if keep.shape != (len(grid),) or keep.dtype != np.bool_:
            raise ValueError(
                f"inside must return {len(grid)} booleans (one per point), got "
                f"{keep.dtype} of shape {keep.shape}"
            )
        if not keep.any():
            raise ValueError("the shape contains no grid point")
        return cls(grid[keep], **material)

    def with_grid_clusters(self, cell: float) -> Body:
        """The same body with overlapping grid clusters of spacing ``cell``."""
        return replace(self, clusters=grid_clusters(self.positions, _spacing(cell, "cell")))

    def moved(self, offset: Sequence[float], angle: float = 0.0) -> Body:
        """The body turned by ``angle`` (radians, about its centre; 2D or about z in 3D)
        and moved by ``offset``: new rest and initial positions."""
        p = self.positions
        c = p.mean(0)
        shift = _reals(offset, "offset", (self.dim,))
        angle = _real(angle, "angle")
        if not np.isfinite([*shift, angle]).all():
            raise ValueError("offset and angle must be finite")
        s, co = np.sin(angle), np.cos(angle)
        r = np.eye(self.dim)
        r[:2, :2] = [[co, -s], [s, co]]
        return replace(self, positions=(p - c) @ r.T + c + shift)


def _positions(value: Any, name: str) -> np.ndarray:
    p = real_array(value, name).astype(np.float64, copy=False)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) == 0:
        raise ValueError(f"{name} must have shape (n, 2) or (n, 3) with n >= 1, got {p.shape}")
    return np.ascontiguousarray(p)


def _spacing(value: object, name: str = "spacing") -> float:
    h = _real(value, name)
    if not (h > 0 and np.isfinite(h)):
        raise ValueError(f"{name} must be positive and finite, got {h}")
    return h


#: The most grid points a builder lays out (a larger box would only fail for want of memory
#: later, or not at all and take hours).
MAX_GRID_POINTS = 2**31


def _grid_axes(lo: np.ndarray, hi: np.ndarray, spacing: float, names: str) -> list[np.ndarray]:
    """The coordinates ``lo, lo + spacing, ...`` up to ``hi`` on each axis."""
    with np.errstate(over="ignore", invalid="ignore"):
        counts = np.floor((hi - lo) / spacing + 0.5) + 1
    if not np.isfinite(counts).all() or np.prod(np.maximum(counts, 1.0)) > MAX_GRID_POINTS:
        raise ValueError(f"{names} make a grid of more than {MAX_GRID_POINTS} points")
    return [np.arange(a, b + spacing / 2, spacing) for a, b in zip(lo, hi)]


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

    Raises
    ------
    ValueError
        For a bad setting, naming it; every argument of the methods and every array
        assigned to :attr:`positions` and :attr:`velocities` is checked where it is given.
    TypeError
        For a value of the wrong type (a string, a complex number, a float where an integer
        is needed).
    MemoryError
        Where memory cannot be had.

    Examples
    --------
    >>> from shapematch.sim import Body, World
    >>> world = World(2, gravity=(0.0, -9.81), ground=0.0)
    >>> box = Body.from_box((0.0, 0.5), (0.3, 0.8), 0.1, mode="linear", stiffness=0.5)
    >>> world.add(box)
    0
    >>> world.step(1 / 60, 120)
    >>> bool(world.positions[:, 1].min() > -0.05)  # resting on the ground
    True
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
        try:
            self._dtype = np.dtype(dtype)
        except TypeError:
            raise TypeError(f"dtype must be float32 or float64, got {dtype!r}") from None
        if self._dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise TypeError(f"dtype must be float32 or float64, got {self._dtype}")
        dim = _integer(dim, "dim", 2, 3)
        self._gravity = np.zeros(dim) if gravity is None else _reals(gravity, "gravity", (dim,))
        w = None if walls is None else _reals(walls, "walls", (2, dim))
        self._w = _core.World(
            dim,
            None if gravity is None else self._gravity.tolist(),
            None if ground is None else _real(ground, "ground"),
            None if w is None else (w[0].tolist(), w[1].tolist()),
            _real(restitution, "restitution"),
            _real(friction, "friction"),
            None if contact_radius is None else _real(contact_radius, "contact_radius"),
        )
        self.bodies: list[Body] = []
        # Room for the particles' masses and forces, grown by doubling so that adding bodies
        # one by one costs their own size; the first len(self) rows are the world's.
        self._room = (np.zeros(0), np.zeros((0, dim)))
        self._masses, self._forces = self._room

    @property
    def dim(self) -> int:
        return self._w.dim

    def __len__(self) -> int:
        return len(self._w)

    def add(self, body: Body) -> int:
        """Add a body; returns its index. Its particles follow those already present."""
        if not isinstance(body, Body):
            raise TypeError(f"body must be a Body, got {type(body).__name__}")
        if body.dim != self.dim:
            raise ValueError(f"a {body.dim}D body cannot join a {self.dim}D world")
        vel = None
        if body.velocities is not None:
            vel = np.ascontiguousarray(body.velocities, dtype=np.float64)
        masses = None
        if body.masses is not None:
            masses = np.ascontiguousarray(np.ravel(body.masses), dtype=np.float64)
        n, held = len(body.positions), len(self._masses)
        room = self._room
        if held + n > len(room[0]):  # had before the core takes the body
            size = max(held + n, 2 * len(room[0]))
            room = (np.empty(size), np.zeros((size, self.dim)))
            room[0][:held], room[1][:held] = self._masses, self._forces
        clusters = None
        if body.clusters is not None:
            # Flat, as (members, starts): the core copies arrays into memory it can refuse.
            starts = np.zeros(len(body.clusters) + 1, dtype=np.int64)
            np.cumsum([len(c) for c in body.clusters], out=starts[1:])
            members = np.fromiter(chain.from_iterable(body.clusters), np.int64, int(starts[-1]))
            clusters = (members, starts)
        index = self._w.add_body(
            body.positions,
            vel,
            masses,
            clusters,
            body.mode,
            body.beta,
            body.stiffness,
            body.rotation,
            body.iterations,
            body.plasticity,
            body.damping,
        )
        self.bodies.append(body)
        room[0][held : held + n] = 1.0 if masses is None else masses
        self._room = room
        self._masses, self._forces = room[0][: held + n], room[1][: held + n]
        return index

    def step(self, h: float, n: int = 1) -> None:
        """Advance ``n`` steps of length ``h`` (the GIL is released meanwhile).

        ``h`` must be a positive, finite, normal float (``ValueError`` naming ``h``), ``n`` an
        integer from 0 to 2⁶³ − 1 (``TypeError`` for a float such as 1.5). Ctrl-C
        raises ``KeyboardInterrupt`` between two steps, with the world as the last whole step
        left it. A step that would overflow a position or velocity raises ``OverflowError``
        and leaves them as they were."""
        self._w.step(_real(h, "h"), _integer(n, "n", 0, _MAX_STEPS))

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a if self._dtype == np.float64 else a.astype(self._dtype)

    @property
    def positions(self) -> np.ndarray:
        """All particle positions ``(n, d)``, body after body (a fresh array)."""
        return self._out(self._w.positions())

    @positions.setter
    def positions(self, x: ArrayLike) -> None:
        self._w.set_positions(self._rows(x, "positions"))

    @property
    def velocities(self) -> np.ndarray:
        """All particle velocities ``(n, d)``."""
        return self._out(self._w.velocities())

    @velocities.setter
    def velocities(self, v: ArrayLike) -> None:
        self._w.set_velocities(self._rows(v, "velocities"))

    def _rows(self, a: ArrayLike, name: str) -> np.ndarray:
        """``(n, d)`` float64 values for the state: checked as :class:`Body` checks its
        arrays, finiteness by the core (``particle i has a non-finite position or velocity``)."""
        return _reals(a, name, (len(self), self.dim))

    def body_slice(self, b: int) -> slice:
        """The rows of body ``b`` in :attr:`positions`."""
        b = count(b, "b", 0)
        if b >= len(self.bodies):
            raise ValueError(f"b: no body {b} (there are {len(self.bodies)})")
        first, size = self._w.body_range(b)
        return slice(first, first + size)

    def pin(self, indices: Sequence[int] | np.ndarray, pinned: bool = True) -> None:
        """Fix particles in place (or release them)."""
        self._w.set_pinned(_indices(indices, "indices", len(self)), flag(pinned, "pinned"))

    def pull(
        self, indices: Sequence[int] | np.ndarray, force: Sequence[float], drag: float = 0.0
    ) -> None:
        """Apply a constant force and a drag ``−drag·v`` to particles (zero force to stop).

        The force must be finite and the drag non-negative and finite (``ValueError`` naming
        them); drag is integrated implicitly, so it only removes energy."""
        idx = _indices(indices, "indices", len(self))
        f = _reals(force, "force", (self.dim,))
        self._w.set_force(idx, f.tolist(), _real(drag, "drag"))
        self._forces[idx] = f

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
        potential ``−Σ m g·x``. Shape matching conserves it up to the swing of the
        symplectic Euler step, which conserves ``E − (h/2) Σ v·∇U`` instead: without gravity
        or pulls E may reach ``(1 + √α/2)/(1 − √α/2)`` times E(0) (2.09 at α = 0.5; see the
        README and ``tests/test_sim_energy.py``); walls, contacts, drag, damping and plastic
        flow only remove it. ``h`` is checked as :meth:`step` checks it."""
        x, v, m = self._w.positions(), self._w.velocities(), self._masses
        kinetic = 0.5 * float(m @ (v * v).sum(1))
        potential = self._w.metrics(_real(h, "h"))["potential"]
        return kinetic + potential - float(m @ (x @ self._gravity))

    def goal_positions(self, h: float) -> np.ndarray:
        """The combined goal of every particle for the current state."""
        return self._out(self._w.goal_positions(_real(h, "h")))

    def plastic_deformations(self) -> np.ndarray:
        """``S_p`` of every cluster, ``(clusters, d, d)``."""
        return self._w.plastic_deformations()

    def metrics(self, h: float) -> dict[str, Any]:
        """Kinetic and shape-matching energy, linear and angular momentum, largest speed.

        ``potential`` is ``Σ_c Σ_i (α/2h²) w_i ‖g_ci − x_i‖²`` over clusters c with split masses
        w_i and goals g_ci: the energy whose gradient a step follows. Gravity's potential is
        not included."""
        return self._w.metrics(_real(h, "h"))
