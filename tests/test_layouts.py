"""Every public function gives the same bits for every memory layout of its array arguments.

The list of functions comes from ``__all__`` of ``shapematch``, ``shapematch.dask`` and
``shapematch.sim``: a new public name fails ``test_every_public_name_is_covered`` until it is
given cases here (or listed as taking no arrays). Each case calls the function with C-ordered
arrays; then each array argument in turn is replaced by the same values in another layout
(Fortran order, strided, negative strides, a zero-stride broadcast, unaligned, read-only,
big-endian) and the result must equal, bit for bit, the result for a C-contiguous copy of
that argument. Arguments of two or more dimensions given as 0-d or 1-d must raise.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import pytest

import shapematch as sm
import shapematch.sim as sim

dask = pytest.importorskip("shapematch.dask")
da = pytest.importorskip("dask.array")


def _c(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x)


def _fortran(x: np.ndarray) -> np.ndarray:
    return np.asfortranarray(x)


def _strided(x: np.ndarray) -> np.ndarray:
    big = np.zeros(tuple(2 * s for s in x.shape), dtype=x.dtype)
    every_other = tuple(slice(None, None, 2) for _ in x.shape)
    big[every_other] = x
    return big[every_other]


def _negative(x: np.ndarray) -> np.ndarray:
    flip = tuple(slice(None, None, -1) for _ in x.shape)
    return np.ascontiguousarray(x[flip])[flip]


def _broadcast(x: np.ndarray) -> np.ndarray:
    # The first item repeated along axis 0 through a zero stride.
    return np.broadcast_to(x[:1], x.shape)


def _unaligned(x: np.ndarray) -> np.ndarray:
    buf = np.zeros(x.nbytes + x.itemsize, dtype=np.uint8)
    y = buf[1 : 1 + x.nbytes].view(x.dtype).reshape(x.shape)
    y[...] = x
    assert not y.flags.aligned or x.itemsize == 1
    return y


def _readonly(x: np.ndarray) -> np.ndarray:
    y = x.copy()
    y.flags.writeable = False
    return y


def _big_endian(x: np.ndarray) -> np.ndarray:
    return x.astype(x.dtype.newbyteorder(">"))


LAYOUTS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "fortran": _fortran,
    "strided": _strided,
    "negative_stride": _negative,
    "broadcast": _broadcast,
    "unaligned": _unaligned,
    "readonly": _readonly,
    "big_endian": _big_endian,
}


class Case(NamedTuple):
    """One call: ``call(**arrays)`` with the named array arguments."""

    name: str
    call: Callable[..., Any]
    arrays: dict[str, np.ndarray]


def _flatten(result: Any) -> list[Any]:
    """Every array and scalar of a result, in order (tuples, lists, dicts, objects with a
    ``positions``-like state are unpacked)."""
    if isinstance(result, dict):
        return [v for k in sorted(result) for v in _flatten(result[k])]
    if isinstance(result, (tuple, list)):
        return [v for item in result for v in _flatten(item)]
    if isinstance(result, da.Array):
        return [np.asarray(result.compute())]
    if isinstance(result, sim.Body):
        fields = (result.positions, result.velocities, result.masses, result.clusters)
        return _flatten([f for f in fields if f is not None])
    return [np.asarray(result)]


def _outcome(call: Callable[..., Any], **arrays: Any) -> Any:
    """The result of a call, or the type and message of the error it raised (a layout may
    make an input degenerate: then both must refuse it alike)."""
    try:
        return call(**arrays)
    except (ValueError, TypeError) as e:
        return (type(e).__name__, str(e))


def _same(a: Any, b: Any) -> None:
    if isinstance(a, tuple) and len(a) == 2 and isinstance(a[1], str):
        assert a == b
        return
    fa, fb = _flatten(a), _flatten(b)
    assert len(fa) == len(fb)
    for x, y in zip(fa, fb):
        assert x.dtype == y.dtype, (x.dtype, y.dtype)
        assert x.shape == y.shape
        # Bit for bit: the byte patterns must match (NaN payloads and signed zeros too).
        assert np.ascontiguousarray(x).tobytes() == np.ascontiguousarray(y).tobytes()


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _points(n: int, d: int, dtype, seed: int) -> np.ndarray:
    return _rng(seed).standard_normal((n, d)).astype(dtype)


def _alignment_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        for d in (2, 3):
            src = _points(7, d, dtype, 1)
            rot = sm.polar(_rng(2).standard_normal((d, d))).rotation.astype(dtype)
            tgt = (1.3 * src @ rot.T + 5.0).astype(dtype)
            batch_src = np.stack([src, src[::-1].copy(), 2 * src]).astype(dtype)
            w = _rng(3).uniform(0.5, 2.0, 7).astype(dtype)
            tag = f"{np.dtype(dtype).name}-{d}d"
            for options in ({}, {"scale": True}, {"reflection": True}):
                opt = ",".join(options) or "rigid"
                cases.append(
                    Case(
                        f"align-{tag}-{opt}",
                        lambda s, t, o=options: sm.align(s, t, **o),
                        {"s": src, "t": tgt},
                    )
                )
                cases.append(
                    Case(
                        f"align-batch-{tag}-{opt}",
                        lambda s, t, o=options: sm.align(s, t, **o),
                        {"s": batch_src, "t": tgt},
                    )
                )
            cases += [
                Case(
                    f"align-weighted-{tag}",
                    lambda s, t, w: sm.align(s, t, weights=w),
                    {"s": src, "t": tgt, "w": w},
                ),
                Case(f"rmsd-{tag}", sm.rmsd, {"source": src, "target": tgt}),
                Case(f"rmsd-batch-{tag}", sm.rmsd, {"source": batch_src, "target": tgt}),
                Case(
                    f"rmsd-plain-{tag}",
                    lambda s, t: sm.rmsd(s, t, superpose=False),
                    {"s": src, "t": tgt},
                ),
                Case(
                    f"rmsd-weighted-{tag}",
                    lambda s, t, w: sm.rmsd(s, t, weights=w),
                    {"s": src, "t": tgt, "w": w},
                ),
                Case(f"align_affine-{tag}", sm.align_affine, {"source": src, "target": tgt}),
                Case(
                    f"Alignment.apply-{tag}",
                    lambda p, s=src, t=tgt: sm.align(s, t).apply(p),
                    {"p": batch_src},
                ),
                Case(
                    f"AffineAlignment.apply-{tag}",
                    lambda p, s=src, t=tgt: sm.align_affine(s, t).apply(p),
                    {"p": src},
                ),
                Case(f"covariance-{tag}", sm.covariance, {"points": batch_src, "weights": w}),
                Case(
                    f"downsample-{tag}",
                    lambda p, o: sm.downsample(p, 0.7, origin=o),
                    {"p": src, "o": src.min(axis=0) - 0.25},
                ),
                Case(
                    f"downsample-default-origin-{tag}", lambda p: sm.downsample(p, 0.7), {"p": src}
                ),
                Case(
                    f"principal_axes-{tag}",
                    lambda p, w: sm.principal_axes(p, weights=w),
                    {"p": batch_src, "w": w},
                ),
                Case(
                    f"anisotropy-{tag}",
                    lambda p: sm.anisotropy(p, 1.5),
                    {"p": _points(30, d, dtype, 4)},
                ),
            ]
            # Reordering: the target's points in another order, with elements (integers for
            # float64, strings for float32), a batch, and given starts. (Fewer cases: the
            # broadcast layout makes all points coincide, every frame an inertia frame.)
            order = _rng(12).permutation(7)
            els = np.array([6, 1, 1, 8, 1, 6, 1])
            names = np.array(["C", "H", "H", "O", "H", "C", "H"])
            starts = np.stack([np.eye(d), rot]).astype(dtype)
            labels = els if dtype == np.float64 else names
            cases += [
                Case(
                    f"reorder-elements-{tag}",
                    lambda s, t, es, et: sm.reorder(s, t, elements=(es, et)),
                    {"s": src, "t": tgt[order], "es": labels, "et": labels[order]},
                ),
                Case(
                    f"reorder-starts-{tag}",
                    lambda s, t, r: sm.reorder(s, t, starts=r),
                    {"s": src, "t": tgt[order], "r": starts},
                ),
            ]
            if d == 2:
                cases.append(
                    Case(
                        f"reorder-batch-{tag}",
                        lambda s, t: sm.reorder(s, t, reflection=True),
                        {"s": batch_src, "t": tgt[order]},
                    )
                )
    return cases


def _procrustes_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        for d in (2, 3):
            rng = _rng(12)
            base = _points(6, d, dtype, 13)
            shapes = np.stack(
                [
                    (base + 0.1 * rng.standard_normal((6, d)))
                    @ sm.polar(rng.standard_normal((d, d))).rotation.T
                    + k
                    for k in range(4)
                ]
            ).astype(dtype)
            w = _rng(14).uniform(0.5, 2.0, 6).astype(dtype)
            result = sm.procrustes(shapes)
            tag = f"{np.dtype(dtype).name}-{d}d"
            cases += [
                Case(f"procrustes-{tag}", sm.procrustes, {"shapes": shapes}),
                Case(
                    f"procrustes-weighted-{tag}",
                    lambda s, w: sm.procrustes(s, weights=w, scale=False),
                    {"s": shapes, "w": w},
                ),
                Case(
                    f"procrustes_distance-{tag}",
                    lambda a, b, w: sm.procrustes_distance(a, b, weights=w, distance="partial"),
                    {"a": shapes, "b": shapes[0], "w": w},
                ),
                Case(
                    f"procrustes_tangent-{tag}",
                    lambda a, m, r=result: sm.procrustes_tangent(
                        r._replace(aligned=a, consensus=m)
                    ),
                    {"a": result.aligned, "m": result.consensus},
                ),
            ]
    return cases


def _matrix_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        for d in (2, 3):
            a = _rng(15).standard_normal((5, 6, d)).astype(dtype)
            b = _rng(16).standard_normal((3, 6, d)).astype(dtype)
            w = _rng(17).uniform(0.5, 2.0, 4).astype(dtype)
            tag = f"{np.dtype(dtype).name}-{d}d"
            cases += [
                Case(f"rmsd_matrix-{tag}", sm.rmsd_matrix, {"a": a}),
                Case(f"rmsd_matrix-block-{tag}", sm.rmsd_matrix, {"a": a, "b": b}),
                Case(
                    f"rmsd_matrix-atoms-{tag}",
                    lambda a, w, i: sm.rmsd_matrix(a, weights=w, atoms=i, condensed=False),
                    {"a": a, "w": w, "i": np.array([5, 0, 2, 3])},
                ),
            ]
    return cases


def _registration_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        for d in (2, 3):
            src = _points(40, d, dtype, 20) * np.array([3.0, 2.0, 1.0][:d], dtype=dtype)
            rot = sm.polar(np.eye(d) + 0.2 * _rng(21).standard_normal((d, d))).rotation
            tgt = (src[5:] @ rot.T + 0.3).astype(dtype)
            normals = _points(35, d, dtype, 22)
            turns = sm.polar(_rng(23).standard_normal((3, d, d))).rotation
            init = np.eye(d + 1)
            init[:d, d] = 0.3
            tag = f"{np.dtype(dtype).name}-{d}d"
            cases += [
                Case(
                    f"icp-{tag}",
                    lambda s, t: sm.icp(s, t, starts=3, max_distance=1.0),
                    {"s": src, "t": tgt},
                ),
                Case(
                    f"icp-plane-{tag}",
                    lambda s, t, n: sm.icp(s, t, method="plane", normals=n, max_distance=1.0),
                    {"s": src, "t": tgt, "n": normals},
                ),
                Case(
                    f"icp-starts-{tag}",
                    lambda s, t, r: sm.icp(s, t, starts=r, kernel="huber"),
                    {"s": src, "t": tgt, "r": turns},
                ),
                Case(
                    f"icp-init-{tag}",
                    lambda s, t, m: sm.icp(s, t, init=m, scale=True, max_distance=1.0),
                    {"s": src, "t": tgt, "m": init},
                ),
                Case(
                    f"icp.apply-{tag}",
                    lambda p, s=src, t=tgt: sm.icp(s, t, max_distance=1.0).apply(p),
                    {"p": src},
                ),
            ]
    return cases


def _decomposition_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        for n in (2, 3):
            a = _rng(5).standard_normal((4, n, n)).astype(dtype)
            tag = f"{np.dtype(dtype).name}-{n}x{n}"
            cases += [
                Case(f"svd-{tag}", sm.svd, {"a": a}),
                Case(f"svd-rotations-{tag}", lambda a: sm.svd(a, rotations=True), {"a": a}),
                Case(f"eigh-{tag}", sm.eigh, {"a": a}),
                Case(f"polar-{tag}", sm.polar, {"a": a}),
                Case(f"det-{tag}", sm.det, {"a": a}),
                Case(f"inv-{tag}", sm.inv, {"a": a}),
            ]
    return cases


def _dask_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        frames = _rng(6).standard_normal((5, 6, 3)).astype(dtype)
        ref = _points(6, 3, dtype, 7)
        mats = _rng(8).standard_normal((5, 3, 3)).astype(dtype)
        tag = np.dtype(dtype).name

        def lazy(f):
            return lambda frames_, ref_: f(da.from_array(frames_, chunks=2), ref_)

        cases += [
            Case(
                f"dask.align-{tag}",
                lazy(lambda b, r: dask.align(b, r, scale=True)),
                {"frames_": frames, "ref_": ref},
            ),
            Case(f"dask.rmsd-{tag}", lazy(dask.rmsd), {"frames_": frames, "ref_": ref}),
            Case(
                f"dask.rmsd_matrix-{tag}",
                lambda frames_, w: dask.rmsd_matrix(
                    da.from_array(frames_, chunks=2),
                    chunk=2,
                    store=tempfile.mkdtemp(suffix=".zarr"),
                    weights=w,
                    overwrite=True,
                ),
                {"frames_": frames, "w": _rng(9).uniform(0.5, 2.0, 6).astype(dtype)},
            ),
            Case(f"dask.svd-{tag}", lambda m: dask.svd(da.from_array(m, chunks=2)), {"m": mats}),
            Case(
                f"dask.polar-{tag}", lambda m: dask.polar(da.from_array(m, chunks=2)), {"m": mats}
            ),
        ]
    return cases


def _simulate(body: sim.Body, positions=None, velocities=None) -> Any:
    world = sim.World(body.dim, gravity=[0.0] * (body.dim - 1) + [-9.81], ground=-2.0)
    world.add(body)
    if positions is not None:
        world.positions = positions
    if velocities is not None:
        world.velocities = velocities
    world.step(1 / 120, n=5)
    return world.positions, world.velocities


def _sim_cases() -> list[Case]:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    pts = _points(12, 3, np.float64, 9)
    vel = _points(12, 3, np.float64, 10)
    masses = _rng(11).uniform(0.5, 2.0, 12)
    return [
        Case("sim.grid_clusters", lambda p: sim.grid_clusters(p, 0.7), {"p": pts}),
        Case("sim.Body.from_points", lambda p: sim.Body.from_points(p, mode="linear"), {"p": pts}),
        Case("sim.Body.from_polygon", lambda p: sim.Body.from_polygon(p, 0.2), {"p": square}),
        Case(
            "sim.Body",
            lambda p, v, m: sim.Body(p, velocities=v, masses=m),
            {"p": pts, "v": vel, "m": masses},
        ),
        Case(
            "sim.Body.moved",
            lambda o: sim.Body.from_points(pts).moved(o, 0.3),
            {"o": np.array([1.0, 2.0, 3.0])},
        ),
        Case(
            "sim.World.step",
            lambda p, v, m: _simulate(sim.Body(p, velocities=v, masses=m, mode="quadratic")),
            {"p": pts, "v": vel, "m": masses},
        ),
        Case(
            "sim.World.positions",
            lambda x, v: _simulate(sim.Body.from_points(pts), x, v),
            {"x": pts + 0.1, "v": vel},
        ),
    ]


def _trajectory_cases() -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        ref = _points(9, 3, dtype, 12)
        turns = sm.polar(_rng(13).standard_normal((4, 3, 3))).rotation
        frames = ref @ np.swapaxes(turns, -1, -2) + 0.05 * _rng(14).standard_normal((4, 9, 3))
        frames = frames.astype(dtype)
        fit = np.array([0, 2, 3, 5, 8])
        w = _rng(15).uniform(0.5, 2.0, 5).astype(dtype)
        tag = np.dtype(dtype).name
        cases += [
            Case(
                f"superpose-{tag}",
                lambda f, r, i, w: sm.superpose(f, r, fit_atoms=i, weights=w),
                {"f": frames, "r": ref, "i": fit, "w": w},
            ),
            Case(
                f"superpose-ref_atoms-{tag}",
                lambda f, r, j, i=fit: sm.superpose(f, r, fit_atoms=i, ref_atoms=j),
                {"f": frames, "r": ref[::-1].copy(), "j": 8 - fit},
            ),
            Case(
                f"rmsf-{tag}",
                lambda f, i, w: sm.rmsf(f, atoms=i, weights=w),
                {"f": frames, "i": fit, "w": w},
            ),
            Case(
                f"rmsf-reference-{tag}",
                lambda f, r: sm.rmsf(f, reference=r),
                {"f": frames, "r": ref},
            ),
            Case(
                f"average_structure-{tag}",
                lambda f, r, i: sm.average_structure(f, reference=r, fit_atoms=i),
                {"f": frames, "r": ref, "i": fit},
            ),
            Case(
                f"average_structure-iterative-{tag}",
                lambda f, w, i=fit: sm.average_structure(f, fit_atoms=i, weights=w, iterative=True),
                {"f": frames, "w": w},
            ),
        ]
    return cases


CASES = (
    _alignment_cases()
    + _registration_cases()
    + _procrustes_cases()
    + _matrix_cases()
    + _decomposition_cases()
    + _dask_cases()
    + _sim_cases()
    + _trajectory_cases()
)

# Public names that take no array arguments (result types whose arrays come from the
# functions above, settings, file readers, constants).
NO_ARRAYS = {
    "shapematch": {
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
        "num_threads",
        "set_num_threads",
        "simd_level",
    },
    "shapematch.dask": {"AlignmentArrays", "from_hdf5", "from_npy", "from_zarr"},
    "shapematch.sim": {"MAX_ITERATIONS", "MODES"},
}


def _covered_names() -> set[str]:
    """Public names the cases exercise, as ``module:name``."""
    prefixes = {"dask.": "shapematch.dask", "sim.": "shapematch.sim"}
    names = set()
    for case in CASES:
        base = case.name.split("-")[0]
        module = "shapematch"
        for prefix, mod in prefixes.items():
            if base.startswith(prefix):
                module, base = mod, base[len(prefix) :]
        names.add(f"{module}:{base.split('.')[0]}")
    return names


def test_every_public_name_is_covered():
    modules = {"shapematch": sm, "shapematch.dask": dask, "shapematch.sim": sim}
    covered = _covered_names()
    missing = [
        f"{mod}:{name}"
        for mod, module in modules.items()
        for name in module.__all__
        if name not in NO_ARRAYS[mod] and f"{mod}:{name}" not in covered
    ]
    assert not missing, f"public names without layout cases: {missing}"


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_every_layout_gives_the_same_bits(case: Case):
    for arg, value in case.arrays.items():
        for layout, make in LAYOUTS.items():
            x = make(value)
            others = {k: _c(v) for k, v in case.arrays.items() if k != arg}
            got = _outcome(case.call, **others, **{arg: x})
            want = _outcome(
                case.call, **others, **{arg: _c(np.asarray(x)).astype(x.dtype.newbyteorder("="))}
            )
            try:
                _same(got, want)
            except AssertionError as e:
                raise AssertionError(
                    f"{case.name}: argument {arg} in layout {layout}: {e}"
                ) from None


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_too_few_dimensions_raise(case: Case):
    for arg, value in case.arrays.items():
        if value.ndim < 2:
            continue
        others = {k: _c(v) for k, v in case.arrays.items() if k != arg}
        for low in (np.asarray(value.flat[0]), value.reshape(-1)):
            with pytest.raises((ValueError, TypeError)):
                case.call(**others, **{arg: low})
