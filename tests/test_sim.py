"""The simulator against a vectorised NumPy reference step, and its Python API."""

from __future__ import annotations

import importlib
import os
import re

import numpy as np
import pytest
from sim_reference import ReferenceWorld

from shapematch.sim import Body, World, grid_clusters


def random_body(rng, d, n=40):
    return rng.uniform(0, 0.5, (n, d))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("mode", ["rigid", "linear", "quadratic"])
@pytest.mark.parametrize("clustered", [False, True])
def test_step_matches_numpy_reference(d, mode, clustered):
    rng = np.random.default_rng(d * 10 + len(mode))
    world, ref = World(d, gravity=[0.0, -9.81, 0.0][:d]), ReferenceWorld(d, [0.0, -9.81, 0.0][:d])
    for k in range(2):
        pos = random_body(rng, d) + k
        vel = rng.standard_normal(pos.shape)
        masses = rng.uniform(0.5, 2.0, len(pos))
        clusters = grid_clusters(pos, 0.2) if clustered else None
        world.add(Body(pos, vel, masses, clusters, mode=mode, beta=0.6, stiffness=0.7))
        ref.add(pos, vel, masses, clusters, mode, 0.6, 0.7)
    # Start from a deformed state so that every term matters.
    x0 = world.positions + 0.05 * rng.standard_normal((len(world), d))
    world.positions = x0
    ref.x = x0.copy()
    h = 1 / 60
    for _ in range(3):
        world.step(h)
        ref.step(h)
    scale = np.abs(ref.x).max()
    np.testing.assert_allclose(world.positions, ref.x, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(world.velocities, ref.v, rtol=0, atol=1e-9 * np.abs(ref.v).max())


def test_bodies_from_shapes():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    b = Body.from_polygon(square, 0.1)
    assert len(b.positions) == 100 and b.dim == 2
    tri = Body.from_polygon([[0, 0], [1, 0], [0, 1]], 0.1)
    assert 40 < len(tri.positions) < 60  # about half the square
    box = Body.from_box((0, 0, 0), (0.2, 0.2, 0.2), 0.1)
    assert len(box.positions) == 27 and box.dim == 3
    ball = Body.from_shape(lambda p: (p**2).sum(1) <= 1.0, (-1, -1, -1), (1, 1, 1), 0.25)
    assert np.all((ball.positions**2).sum(1) <= 1.0)
    clustered = box.with_grid_clusters(0.1)
    assert sorted({i for c in clustered.clusters for i in c}) == list(range(27))
    moved = box.moved((1.0, 0.0, 0.0), angle=np.pi / 2)
    np.testing.assert_allclose(moved.positions.mean(0) - box.positions.mean(0), [1, 0, 0])


def test_world_api_and_errors():
    w = World(2, gravity=(0, -9.81), ground=0.0, dtype=np.float32)
    i = w.add(Body.from_box((0.0, 0.2), (0.2, 0.4), 0.1, stiffness=0.5))
    assert i == 0 and len(w) == 9
    assert w.positions.dtype == np.float32
    w.pin([0])
    before = w.positions[0].copy()
    w.step(0.01, n=50)
    np.testing.assert_array_equal(w.positions[0], before)
    # A uniform pull moves the centre of mass as a free particle would (shape matching
    # conserves momentum): symplectic Euler gives x_n = x_0 + h² a n(n + 1)/2.
    free = World(2)
    free.add(Body.from_box((0.0, 0.0), (0.2, 0.2), 0.1, stiffness=0.5))
    start = free.positions.mean(0)
    free.pull(range(9), force=(2.0, 0.0))
    free.step(0.01, n=50)
    np.testing.assert_allclose(
        free.positions.mean(0) - start, [1e-4 * 2.0 * 50 * 51 / 2, 0], atol=1e-12
    )
    m = w.metrics(0.01)
    assert set(m) == {"kinetic", "potential", "linear_momentum", "angular_momentum", "max_speed"}
    assert w.body_slice(0) == slice(0, 9)
    with pytest.raises(ValueError, match="mode"):
        Body.from_box((0, 0), (1, 1), 0.5, mode="soft")
    with pytest.raises(ValueError, match="2D body cannot join a 3D world"):
        World(3).add(Body.from_box((0, 0), (1, 1), 0.5))
    with pytest.raises(ValueError, match="stiffness"):
        World(2).add(Body.from_box((0, 0), (1, 1), 0.5, stiffness=2.0))
    with pytest.raises(ValueError, match="particle 9"):
        World(2).add(Body.from_box((0, 0), (1, 1), 0.5, clusters=[[0, 9]]))
    with pytest.raises(ValueError, match="dim"):
        World(4)
    with pytest.raises(ValueError, match="time step"):
        w.step(0.0)
    with pytest.raises(ValueError, match=r"positions must have shape \(9, 2\), got \(3, 2\)"):
        w.positions = np.zeros((3, 2))
    with pytest.raises(ValueError, match=r"shape \(9, 2\)"):
        w.positions = np.zeros((9, 3))


def test_momentum_from_python():
    rng = np.random.default_rng(3)
    w = World(3)
    pos = random_body(rng, 3, 60)
    w.add(
        Body(
            pos,
            rng.standard_normal(pos.shape),
            clusters=grid_clusters(pos, 0.2),
            mode="quadratic",
            beta=0.5,
            stiffness=0.6,
        )
    )
    p0 = np.array(w.metrics(0.01)["linear_momentum"])
    l0 = np.array(w.metrics(0.01)["angular_momentum"])
    w.step(0.01, n=500)
    m = w.metrics(0.01)
    np.testing.assert_allclose(m["linear_momentum"], p0, atol=1e-10 * 60)
    np.testing.assert_allclose(m["angular_momentum"], l0, atol=1e-10 * 60)


def test_deterministic_whatever_the_thread_count():
    import shapematch as sm

    def run(threads):
        sm.set_num_threads(threads)
        w = World(3, gravity=(0.0, -9.81, 0.0), ground=0.0, contact_radius=0.03)
        for k in range(40):  # enough clusters and particles to take the parallel path
            box = Body.from_box((0, 0, 0), (0.3, 0.3, 0.3), 0.1, mode="quadratic", stiffness=0.5)
            w.add(box.with_grid_clusters(0.15).moved((0.32 * (k % 8), 0.2 + 0.32 * (k // 8), 0.0)))
        w.step(1 / 120, n=30)
        return w.positions

    before = sm.num_threads()
    try:
        np.testing.assert_array_equal(run(1), run(2))
    finally:
        sm.set_num_threads(before)


# Every public setting of the simulator against the same probes. The settings are read off
# the API (Body's fields, the public methods' and World's parameters, the settable
# properties), so a new one without a row here fails `test_every_setting_has_a_row`.
PROBES = ("nan", "inf", "-inf", "zero", "negative", "huge_int", "shape", "dtype")
NAN, INF = float("nan"), float("inf")


def _world(d=2):
    w = World(d)
    w.add(Body.from_box((0.0,) * d, (0.2,) * d, 0.1))
    return w


def _scalar(ok=0.5):
    return {"nan": NAN, "inf": INF, "-inf": -INF, "zero": 0.0, "negative": -ok,
            "huge_int": 2**64, "shape": [ok, ok], "dtype": complex(ok, 1.0)}  # fmt: skip


def _integer():
    return {"nan": NAN, "inf": INF, "-inf": -INF, "zero": 0, "negative": -1,
            "huge_int": 2**64, "shape": [1, 2], "dtype": 1.5}  # fmt: skip


def _array(base, wrong_shape):
    base = np.asarray(base, dtype=float)

    def with_value(v):
        a = base.copy()
        a.flat[0] = v
        return a

    return {"nan": with_value(NAN), "inf": with_value(INF), "-inf": with_value(-INF),
            "zero": np.zeros_like(base), "negative": -base,
            "huge_int": np.full(base.shape, 2**64 - 1, dtype=np.uint64),
            "shape": np.zeros(wrong_shape), "dtype": base.astype(complex)}  # fmt: skip


def _indices():
    return {"nan": [NAN], "inf": [INF], "-inf": [-INF], "zero": [0], "negative": [-1],
            "huge_int": [2**64], "shape": [[0, 1], [2, 3]], "dtype": ["a"]}  # fmt: skip


def _other(*, zero, negative, dtype):
    """Probes of an argument that is no number: every one the wrong type but those given."""
    return {"nan": NAN, "inf": INF, "-inf": -INF, "zero": zero, "negative": negative,
            "huge_int": 2**64, "shape": [[1, 2]], "dtype": dtype}  # fmt: skip


BOX = Body.from_box((0.0, 0.0), (0.2, 0.2), 0.1)  # 9 particles
P = BOX.positions


def _body(**kw):
    World(2).add(Body(P, **kw))


def _state(name):
    def put(v):
        setattr(_world(), name, v)

    return put


# (owner, parameter): (call with the probe, probes, the probes that are valid, what the
# message must name).
ROWS = {
    ("Body", "positions"): (lambda v: World(2).add(Body(v)), _array(P, (9, 4)),
                            {"zero", "negative", "huge_int"}, "position"),
    ("Body", "velocities"): (lambda v: _body(velocities=v), _array(P, (9, 3)),
                             {"zero", "negative", "huge_int"}, "velocit"),
    ("Body", "masses"): (lambda v: _body(masses=v), _array(np.ones(9), (8,)),
                         {"huge_int"}, "mass"),
    ("Body", "clusters"): (lambda v: _body(clusters=[list(range(9)), *np.atleast_2d(v).tolist()]),
                           _indices(), {"zero", "shape"}, "clusters"),
    ("Body", "mode"): (lambda v: _body(mode=v), _other(zero=0, negative="soft", dtype=b"rigid"),
                       set(), "mode"),
    ("Body", "beta"): (lambda v: _body(mode="linear", beta=v), _scalar(), {"zero"}, "beta"),
    ("Body", "stiffness"): (lambda v: _body(stiffness=v), _scalar(), {"zero"}, "stiffness"),
    ("Body", "rotation"): (lambda v: _body(rotation=v), _other(zero=0, negative="exact", dtype=1.0),
                           set(), "rotation"),
    ("Body", "iterations"): (lambda v: _body(rotation="warm", iterations=v), _integer(), set(),
                             "iterations"),
    ("Body", "plasticity"): (lambda v: _body(plasticity=v), _array([0.1, 1.0, 0.5], (2,)),
                             {"zero", "huge_int"}, "plasticity"),
    ("Body", "damping"): (lambda v: _body(damping=v), _scalar(), {"zero"}, "damping"),
    ("Body.from_points", "points"): (lambda v: World(2).add(Body.from_points(v)), _array(P, (9, 1)),
                                     {"zero", "negative", "huge_int"}, "points|position"),
    ("Body.from_polygon", "polygon"): (lambda v: Body.from_polygon(v, 0.1),
                                       _array([[0, 0], [1, 0], [0, 1]], (3, 3)),
                                       {"negative"}, "polygon"),
    ("Body.from_polygon", "spacing"): (lambda v: Body.from_polygon([[0, 0], [1, 0], [0, 1]], v),
                                       _scalar(0.1), set(), "spacing"),
    ("Body.from_box", "lower"): (lambda v: Body.from_box(v, (1.0, 1.0), 0.5),
                                 _array([0.0, 0.0], (3,)), {"zero", "negative"}, "lower"),
    ("Body.from_box", "upper"): (lambda v: Body.from_box((0.0, 0.0), v, 0.5),
                                 _array([1.0, 1.0], (3,)), {"zero"}, "upper"),
    ("Body.from_box", "spacing"): (lambda v: Body.from_box((0, 0), (1, 1), v), _scalar(),
                                   {"huge_int"}, "spacing"),
    ("Body.from_shape", "inside"): (lambda v: Body.from_shape(v, (0, 0), (1, 1), 0.5),
                                    _other(zero=lambda p: np.ones(3, bool),
                                           negative=lambda p: np.ones(len(p)), dtype="x"),
                                    set(), "inside"),
    ("Body.from_shape", "lower"): (lambda v: Body.from_shape(lambda p: np.ones(len(p), bool),
                                                             v, (1.0, 1.0), 0.5),
                                   _array([0.0, 0.0], (3,)), {"zero", "negative"}, "lower"),
    ("Body.from_shape", "upper"): (lambda v: Body.from_shape(lambda p: np.ones(len(p), bool),
                                                             (0.0, 0.0), v, 0.5),
                                   _array([1.0, 1.0], (3,)), {"zero"}, "upper"),
    ("Body.from_shape", "spacing"): (lambda v: Body.from_shape(lambda p: np.ones(len(p), bool),
                                                               (0, 0), (1, 1), v),
                                     _scalar(), {"huge_int"}, "spacing"),
    ("Body.with_grid_clusters", "cell"): (lambda v: BOX.with_grid_clusters(v), _scalar(0.1),
                                          {"huge_int"}, "cell"),
    ("Body.moved", "offset"): (lambda v: BOX.moved(v), _array([1.0, 1.0], (3,)),
                               {"zero", "negative", "huge_int"}, "offset"),
    ("Body.moved", "angle"): (lambda v: BOX.moved((0, 0), v), _scalar(),
                              {"zero", "negative", "huge_int"}, "angle"),
    ("grid_clusters", "points"): (lambda v: grid_clusters(v, 0.1), _array(P, (9, 1)),
                                  {"zero", "negative", "huge_int"}, "points|position"),
    ("grid_clusters", "cell"): (lambda v: grid_clusters(P, v), _scalar(0.1), {"huge_int"},
                                "cell"),
    ("World", "dim"): (lambda v: World(v), _integer(), set(), "dim"),
    ("World", "gravity"): (lambda v: World(2, gravity=v), _array([0.0, -9.81], (3,)),
                           {"zero", "negative", "huge_int"}, "gravity"),
    ("World", "ground"): (lambda v: World(2, ground=v), _scalar(), {"zero", "negative", "huge_int"},
                          "ground"),
    ("World", "walls"): (lambda v: World(2, walls=v), _array([[-1.0, -1.0], [1.0, 1.0]], (2, 3)),
                         set(), "walls"),
    ("World", "restitution"): (lambda v: World(2, restitution=v), _scalar(), {"zero"},
                               "restitution"),
    ("World", "friction"): (lambda v: World(2, friction=v), _scalar(), {"zero"}, "friction"),
    ("World", "contact_radius"): (lambda v: World(2, contact_radius=v), _scalar(), {"huge_int"},
                                  "contact_radius"),
    ("World", "dtype"): (lambda v: World(2, dtype=v),
                         _other(zero=0, negative=np.int32, dtype=np.complex64), set(), "dtype"),
    ("World.add", "body"): (lambda v: World(2).add(v), _other(zero=0, negative=P, dtype="box"),
                            set(), "body"),
    ("World.step", "h"): (lambda v: _world().step(v), _scalar(0.01), {"huge_int"}, "h"),
    ("World.step", "n"): (lambda v: _world().step(0.01, v), _integer(), {"zero"}, "n"),
    ("World.body_slice", "b"): (lambda v: _world().body_slice(v), _integer(), {"zero"}, "b"),
    ("World.pin", "indices"): (lambda v: _world().pin(v), _indices(), {"zero", "shape"},
                               "indices"),
    ("World.pin", "pinned"): (lambda v: _world().pin([0], v), _integer(), {"zero"}, "pinned"),
    ("World.pull", "indices"): (lambda v: _world().pull(v, (1.0, 0.0)), _indices(),
                                {"zero", "shape"}, "indices"),
    ("World.pull", "force"): (lambda v: _world().pull([0], v), _array([1.0, 0.0], (3,)),
                              {"zero", "negative", "huge_int"}, "force"),
    ("World.pull", "drag"): (lambda v: _world().pull([0], (0.0, 0.0), v), _scalar(),
                             {"zero", "huge_int"}, "drag"),
    ("World.energy", "h"): (lambda v: _world().energy(v), _scalar(0.01), {"huge_int"}, "h"),
    ("World.metrics", "h"): (lambda v: _world().metrics(v), _scalar(0.01), {"huge_int"}, "h"),
    ("World.goal_positions", "h"): (lambda v: _world().goal_positions(v), _scalar(0.01),
                                    {"huge_int"}, "h"),
    ("World.positions", "="): (_state("positions"), _array(np.ones((9, 2)), (9, 3)),
                               {"zero", "negative", "huge_int"}, "position"),
    ("World.velocities", "="): (_state("velocities"), _array(np.ones((9, 2)), (8, 2)),
                                {"zero", "negative", "huge_int"}, "velocit"),
    ("set_num_threads", "n"): (None, _integer(), set(), "threads"),
}  # fmt: skip


def _api_settings():
    """(owner, parameter) of every public setting, read off the API."""
    import dataclasses
    import inspect

    import shapematch as sm
    from shapematch import sim

    out = {("Body", f.name) for f in dataclasses.fields(Body)}
    skip = {"self", "cls", "material"}

    def params(owner, fn):
        return {(owner, p) for p in inspect.signature(fn).parameters if p not in skip}

    for cls in (Body, World):
        for name, member in vars(cls).items():
            if name.startswith("_") and name != "__init__":
                continue
            owner = cls.__name__ if name == "__init__" else f"{cls.__name__}.{name}"
            if isinstance(member, property):
                if member.fset is not None:
                    out.add((owner, "="))
                continue
            fn = member.__func__ if isinstance(member, classmethod | staticmethod) else member
            if callable(fn):
                out |= params(owner, fn)
    out |= params("grid_clusters", sim.grid_clusters)
    out.add(("set_num_threads", next(iter(inspect.signature(sm.set_num_threads).parameters))))
    return out


def test_every_setting_has_a_row():
    missing = _api_settings() - set(ROWS)
    assert not missing, f"settings without a row in ROWS: {sorted(missing)}"


@pytest.mark.parametrize("key", sorted(ROWS), ids=lambda k: ".".join(k))
def test_every_setting_is_checked(key):
    call, probes, valid, name = ROWS[key]
    assert set(probes) == set(PROBES)
    if call is None:  # set_num_threads: changes the process's pool, restored after
        import shapematch as sm

        before = sm.num_threads()

        def call(v):
            sm.set_num_threads(v)
            sm.set_num_threads(before)

    for probe in PROBES:
        value = probes[probe]
        if probe in valid:
            call(value)
            continue
        with pytest.raises((ValueError, TypeError)) as e:
            call(value)
        assert re.search(name, str(e.value)), f"{probe}: {e.value!r} does not name {name}"


def test_state_setters_refuse_what_a_body_refuses():
    # The same message as Body's, where the next step once raised a misleading OverflowError.
    w = _world()
    x, v = w.positions, w.velocities
    bad = np.ones((9, 2))
    bad[3, 1] = NAN
    message = "particle 3 has a non-finite position or velocity"
    for body in (Body(bad), Body(P, velocities=bad)):
        with pytest.raises(ValueError, match=message):
            World(2).add(body)
    for name in ("positions", "velocities"):
        with pytest.raises(ValueError, match=f"^{name} must be finite: {message}"):
            setattr(w, name, bad)
    np.testing.assert_array_equal(w.positions, x)
    np.testing.assert_array_equal(w.velocities, v)


def test_integer_settings_of_the_issue():
    w = _world()
    before = w.positions
    with pytest.raises(TypeError, match=r"^n must be an integer"):
        w.step(0.01, 1.5)  # once silently 1 step
    with pytest.raises(ValueError, match=r"^n must be at most"):
        w.step(0.01, 2**64)
    np.testing.assert_array_equal(w.positions, before)
    with pytest.raises(ValueError, match="iterations must be at most 1000"):
        Body(P, rotation="warm", iterations=10**12)
    with pytest.raises(ValueError, match=r"clusters\[0\]: no particle -1"):
        Body(P, clusters=[[-1, 2]])
    with pytest.raises(ValueError, match=r"clusters must be None .* got \[\]"):
        Body(P, clusters=[])


def test_thread_counts_beyond_the_cap_are_refused_at_once():
    import shapematch as sm

    before = sm.num_threads()
    for n in (-1, 0, 1025, 100_000, 2**40, 2**64):
        with pytest.raises(ValueError, match="from 1 to 1024"):
            sm.set_num_threads(n)
    assert sm.num_threads() == before


def limited(code, limit_bytes, **kw):
    """Run Python ``code`` in a child whose address space is capped at ``limit_bytes``. The
    child sets the limit itself, first thing: a ``preexec_fn`` runs between fork and exec of
    a threaded parent (pytest's, with the library's pool), which Python warns may deadlock."""
    import subprocess
    import sys

    prologue = (
        f"import resource\nresource.setrlimit(resource.RLIMIT_AS, ({limit_bytes}, {limit_bytes}))\n"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", prologue + code], env=env,
                          capture_output=True, text=True, **kw)  # fmt: skip


def test_simulate_keeps_a_bounded_number_of_frames(tmp_path, monkeypatch):
    # Memory must not grow with --steps (10⁸ steps once grew to 443 MB in 15 s and aborted):
    # past MAX_FRAMES every other frame is dropped, and the CSV goes to disk row by row.
    from click.testing import CliRunner
    from PIL import Image

    cmd = importlib.import_module("shapematch.cli.simulate")

    monkeypatch.setattr(cmd, "MAX_FRAMES", 6)
    out = tmp_path / "x.gif"
    r = CliRunner().invoke(
        cmd.simulate, ["inverted", "--steps", "50", "--every", "1", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    # Frames at steps 0, 1, ..., doubled at the 7th (0, 2, 4, 6), the 7th again (0, 4, ..., 24)
    # and so on: steps 0, 16, 32, 48 at the end.
    with Image.open(out) as im:
        assert im.n_frames == 4
    rows = np.loadtxt(out.with_suffix(".csv"), delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rows[:, 0], np.arange(1, 51))


def test_simulate_out_of_memory_is_one_line(tmp_path):
    # Address-space limits from just above what the command line needs to import, upward in
    # 10 MiB steps until a run fits. The lowest may fail in NumPy's own start-up (OpenBLAS's
    # message, exit 1), before the command line runs; from the first run that gets that far,
    # every one ends in success or in one line on stderr with exit status 2 (never an abort,
    # a Rust backtrace or a Python traceback), and at least one is the out-of-memory line.
    import subprocess
    import sys

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    probe = "import shapematch.cli; print(open('/proc/self/status').read())"
    status = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                            text=True, check=True).stdout  # fmt: skip
    peak_kb = next(
        int(line.split()[1]) for line in status.splitlines() if line.startswith("VmPeak")
    )
    args = ["shapematch", "simulate", "cubes", "--steps", "100", "--out", str(tmp_path / "x.gif"),
            "--force"]  # fmt: skip
    cli = f"import runpy, sys\nsys.argv = {args!r}\n"
    cli += "runpy.run_module('shapematch', run_name='__main__')\n"
    outcomes = []
    for extra in range(20, 400, 10):
        r = limited(cli, (peak_kb << 10) + (extra << 20), timeout=120)
        lines = r.stderr.strip().splitlines()
        outcomes.append((extra, r.returncode, lines))
        if r.returncode == 0:
            break
        if r.returncode == 1 and all(rc == 1 for _, rc, _ in outcomes):
            continue  # start-up
        assert r.returncode == 2 and len(lines) == 1, outcomes[-1]
        assert lines[0].startswith("shapematch: error: "), outcomes[-1]
    assert outcomes[-1][1] == 0, outcomes
    assert any("out of memory" in "".join(lines) for _, _, lines in outcomes), outcomes


def test_a_body_too_large_for_memory_is_a_memory_error():
    # In a 1 GiB address space 10⁷ particles fit as NumPy's array but not in the world: the
    # core's reservation fails (once an abort that took the interpreter with it), the world
    # stays as it was and steps on.
    code = (
        "import numpy as np\n"
        "from shapematch.sim import Body, World\n"
        "w = World(3)\n"
        "w.add(Body(np.zeros((4, 3))))\n"
        "try:\n"
        "    w.add(Body(np.zeros((10**7, 3))))\n"
        "except MemoryError as e:\n"
        "    print('MemoryError', e)\n"
        "w.step(0.01)\n"
        "print(len(w), len(w.bodies))\n"
    )

    r = limited(code, 1 << 30, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("MemoryError could not allocate") and lines[1:] == ["4 1"], lines


# A child that makes a world of one plastic, quadratic 3D body (grid clusters, damping) with
# contacts, walls and gravity, then, under an address-space limit of argv[1] bytes above what
# it holds, adds a second such body of 27,000 particles right through the first and steps
# three times: the contacts' pairs (about 7 per particle) need several times the memory
# that adding the body leaves free, so that some limits fail in a step and not only in the
# add. It prints how far it got before any MemoryError (0: nothing; 1: added; 4: all three
# steps), then lifts the limit, does what is left and prints a digest of the final state.
_SWEEP_CHILD = """
import hashlib, resource, sys
import numpy as np
from shapematch.sim import Body, World

def body(n, off):
    g = np.stack(np.meshgrid(*[np.arange(n) * 0.1] * 3, indexing="ij"), -1).reshape(-1, 3)
    b = Body(g + off, mode="quadratic", plasticity=(0.01, 5.0, 0.5), damping=0.1,
             stiffness=0.7, velocities=np.full(g.shape, 0.3))
    return b.with_grid_clusters(0.25)

def world(n):
    w = World(3, gravity=[0, -9.8, 0], ground=-0.5, walls=([-9] * 3, [9] * 3),
              friction=0.2, contact_radius=0.06)
    w.add(body(n, 0.0))
    w.step(1 / 60)
    return w

small = world(4)  # warm-up: the pool's threads, lazy imports
small.add(body(4, 0.03))
small.step(1 / 60)
w = world(30)
second = body(30, np.array([0.03, 0.02, 0.01]))
vm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmSize"))
done = 0
resource.setrlimit(resource.RLIMIT_AS, ((vm << 10) + int(sys.argv[1]), resource.RLIM_INFINITY))
try:
    w.add(second)
    done = 1
    for _ in range(3):
        w.step(1 / 60)
        done += 1
except MemoryError:
    pass
resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
print(done)
if done == 0:
    w.add(second)
for _ in range(max(3 - max(done - 1, 0), 0)):
    w.step(1 / 60)
print(hashlib.sha256(w.positions.tobytes() + w.velocities.tobytes()).hexdigest())
"""


def test_running_out_of_memory_anywhere_in_the_simulator_is_a_memory_error():
    # Address-space limits between 0 and 192 MiB above the child's size, bisected to 256 KiB
    # where adding the body starts to fit, then 2 MiB apart for 12 MiB above that (the
    # steps' contacts): some runs fail in adding the body and some in a step. Each run either
    # fits or raises MemoryError (never an abort), and the world it leaves is whole: lifting
    # the limit and going on gives the same state, bit for bit, as a run that never ran out
    # (a failed add or step changed nothing).
    import subprocess
    import sys

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    runs = {}

    def done(extra):
        r = subprocess.run([sys.executable, "-c", _SWEEP_CHILD, str(extra)], env=env,
                           capture_output=True, text=True, timeout=120)  # fmt: skip
        assert r.returncode == 0 and "memory allocation" not in r.stderr, (extra, r.stderr)
        reached, state = r.stdout.split()
        runs[extra] = (int(reached), state)
        return int(reached)

    lo, hi = 0, 192 << 20
    assert done(lo) == 0 and done(hi) == 4, runs
    while hi - lo > 256 << 10:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if done(mid) > 0 else (mid, hi)
    for extra in range(hi, hi + (12 << 20), 2 << 20):
        done(extra)
    reached = {r for r, _ in runs.values()}
    assert {0, 4} <= reached and reached & {1, 2, 3}, runs
    assert len({state for _, state in runs.values()}) == 1, runs


def test_masses_and_forces_follow_the_bodies_added_one_by_one():
    """The world's masses and pulls, kept in room grown as bodies come, against their
    concatenation: a pull stays where it was as later bodies are added, and theirs are 0."""
    rng = np.random.default_rng(11)
    w = World(2)
    masses, forces = [], []
    for k in range(9):
        n = int(rng.integers(1, 6))
        m = rng.uniform(0.5, 2.0, n) if k % 2 else None
        w.add(Body.from_points(rng.standard_normal((n, 2)), masses=m))
        masses.append(np.ones(n) if m is None else m)
        forces.append(np.zeros((n, 2)))
        if k == 3:
            w.pull([0, len(w) - 1], (1.5, -2.0))
            forces[0][0] = forces[-1][-1] = (1.5, -2.0)
    np.testing.assert_array_equal(w.masses, np.concatenate(masses))
    np.testing.assert_array_equal(w.forces, np.concatenate(forces))
