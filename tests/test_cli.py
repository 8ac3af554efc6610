"""The command line through a subprocess: every format, option and error path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import shapematch as sm
from reference import rotation, umeyama
from shapematch.io import read_points

CLI = [sys.executable, "-m", "shapematch"]


def run(*args, cwd=None, ok=True):
    p = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd)
    if ok:
        assert p.returncode == 0, p.stderr
    return p


def fail(*args, cwd=None, pattern=""):
    p = run(*args, cwd=cwd, ok=False)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    assert len(p.stderr.splitlines()) == 1, p.stderr
    assert pattern.lower() in p.stderr.lower(), p.stderr
    return p


@pytest.fixture
def pair3d():
    rng = np.random.default_rng(0)
    src = rng.standard_normal((12, 3)) * 3
    r = rotation(3, rng)
    dst = src @ r.T + [1.0, -2.0, 0.5]
    return src, dst, r


def write_text(path: Path, pts, header=True, sep=" "):
    lines = (["x y z"[: 2 * pts.shape[1] - 1]] if header else []) + [
        sep.join(f"{v:.12g}" for v in p) for p in pts
    ]
    path.write_text("\n".join(lines) + "\n")


def write_xyz(path: Path, frames):
    out = []
    for k, f in enumerate(frames):
        out += [str(len(f)), f"frame {k}"] + [f"C {x:.12g} {y:.12g} {z:.12g}" for x, y, z in f]
    path.write_text("\n".join(out) + "\n")


def write_pdb(path: Path, models, names=None):
    out = []
    for m, pts in enumerate(models):
        out.append(f"MODEL     {m + 1:4d}")
        for i, (x, y, z) in enumerate(pts):
            name = names[i] if names else "CA"
            out.append(
                f"ATOM  {i + 1:5d}  {name:<3s} ALA A{i + 1:4d}    "
                f"{x:8.3f}{y:8.3f}{z:8.3f}  1.00  0.00           C"
            )
        out.append("ENDMDL")
    out.append("END")
    path.write_text("\n".join(out) + "\n")


def write_obj(path: Path, pts):
    path.write_text(
        "# test\n" + "".join(f"v {x:.12g} {y:.12g} {z:.12g}\n" for x, y, z in pts) + "f 1 2 3\n"
    )


def write_ply(path: Path, pts):
    plyfile = pytest.importorskip("plyfile")
    v = np.array([tuple(p) for p in pts], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=True).write(str(path))


def test_demo(tmp_path):
    figs = tmp_path / ("figures-" * 12)  # a path longer than a terminal's 80 columns
    p = run("demo", "--out", figs)
    assert "rotation angle" in p.stdout and "RMSD before" in p.stdout
    # Piped output is never hard-wrapped: each path is whole on the line that names it.
    assert str(figs / "unicorn_onto_lion_rigid.png") in p.stdout.splitlines()[-1]
    for tag in ("rigid", "similarity"):
        png = figs / f"unicorn_onto_lion_{tag}.png"
        svg = png.with_suffix(".svg")
        assert svg.stat().st_size > 10_000
        image = pytest.importorskip("matplotlib.image").imread(png)
        assert image.shape[0] > 300 and image.shape[1] > 600
        assert image[..., :3].std() > 0.05  # not blank
    # The printed angle is the fit's, from atan2 (sign included).
    from shapematch._data import load_shape

    fit = sm.align(load_shape("unicorn"), load_shape("lion"))
    angle = np.degrees(np.arctan2(fit.rotation[1, 0], fit.rotation[0, 0]))
    assert f"{angle:.3f} degrees" in p.stdout


@pytest.mark.parametrize("fmt", ["txt", "csv", "npy", "xyz", "pdb", "obj", "ply"])
def test_align_each_format(tmp_path, pair3d, fmt):
    src, dst, r = pair3d
    paths = []
    for name, pts in (("src", src), ("dst", dst)):
        path = tmp_path / f"{name}.{fmt}"
        if fmt == "txt":
            write_text(path, pts)
        elif fmt == "csv":
            write_text(path, pts, sep=",")
        elif fmt == "npy":
            np.save(path, pts)
        elif fmt == "xyz":
            write_xyz(path, [pts])
        elif fmt == "pdb":
            write_pdb(path, [pts])
        elif fmt == "obj":
            write_obj(path, pts)
        else:
            write_ply(path, pts)
        paths.append(path)
    out = tmp_path / f"aligned.{fmt}"
    p = run("align", *paths, "-o", out, "--json")
    report = json.loads(p.stdout)
    tol = 1e-2 if fmt == "pdb" else 1e-9  # PDB stores 3 decimals
    np.testing.assert_allclose(report["rotation"], r, atol=tol)
    assert report["rank"] == 3 and report["rmsd_after"] < 10 * tol
    assert report["rmsd_before"] > 1
    again = read_points(out)
    np.testing.assert_allclose(again.points, dst, atol=10 * tol)


def test_align_options_and_outputs(tmp_path):
    rng = np.random.default_rng(1)
    src = rng.standard_normal((20, 2))
    mirror = src * [-1, 1] * 2.0
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_text(a, src)
    write_text(b, mirror)
    plain = json.loads(run("align", a, b, "--json").stdout)
    assert np.linalg.det(plain["rotation"]) == pytest.approx(1)
    assert "angle_degrees" in plain
    free = json.loads(run("align", a, b, "--json", "--reflection", "--scale").stdout)
    assert np.linalg.det(free["rotation"]) == pytest.approx(-1)
    assert free["scale"] == pytest.approx(2.0)
    assert free["rmsd_after"] < 1e-9
    w = tmp_path / "w.txt"
    weights = rng.uniform(0.1, 1, 20)
    w.write_text("\n".join(map(str, weights)))
    weighted = json.loads(run("align", a, b, "--json", "--weights", w).stdout)
    ref_r, *_ = umeyama(src, mirror, weights)
    np.testing.assert_allclose(weighted["rotation"], ref_r, atol=1e-9)
    fig = tmp_path / "fig.png"
    human = run("align", a, b, "--plot", fig)
    assert "RMSD before" in human.stdout and fig.stat().st_size > 10_000


def test_align_frame_and_select(tmp_path, pair3d):
    src, dst, r = pair3d
    xyz = tmp_path / "traj.xyz"
    write_xyz(xyz, [src + 100, dst])
    ref = tmp_path / "ref.xyz"
    write_xyz(ref, [src])
    # Frame 1 of the trajectory against the single-frame reference.
    report = json.loads(run("align", ref, xyz, "--target-frame", "1", "--json").stdout)
    np.testing.assert_allclose(report["rotation"], r, atol=1e-9)
    # --frame is both inputs' frame: never ignored for a single-frame file.
    fail("align", ref, xyz, "--frame", "1", pattern="ref.xyz: frame 1 out of range")
    fail("align", ref, xyz, "--target-frame", "2", pattern="frame 2 out of range")
    names = ["N", "CA", "C"] * 4
    pdb_a, pdb_b = tmp_path / "a.pdb", tmp_path / "b.pdb"
    write_pdb(pdb_a, [src], names)
    write_pdb(pdb_b, [dst], names)
    ca = json.loads(run("align", pdb_a, pdb_b, "--select", "ca", "--json").stdout)
    np.testing.assert_allclose(ca["rotation"], r, atol=1e-2)


def test_rmsd_command(tmp_path, pair3d):
    src = pair3d[0]
    rng = np.random.default_rng(2)
    frames = [src @ rotation(3, rng).T + rng.standard_normal((12, 3)) * s for s in (0, 0.1, 0.5)]
    ref = tmp_path / "ref.xyz"
    write_xyz(ref, [src])
    traj = tmp_path / "traj.xyz"
    write_xyz(traj, frames)
    p = run("rmsd", ref, traj)
    rows = p.stdout.strip().splitlines()
    assert rows[0] == "frame,source,rmsd" and len(rows) == 4
    values = [float(r.split(",")[-1]) for r in rows[1:]]
    expect = [umeyama(f, src)[3] for f in frames]
    np.testing.assert_allclose(values, expect, atol=1e-9)
    single = [tmp_path / f"f{i}.npy" for i in range(25)]  # enough files for a progress bar
    for path in single:
        np.save(path, frames[1])
    out = tmp_path / "rmsd.csv"
    run("rmsd", ref, *single, "-o", out, "--plot", tmp_path / "rmsd.png")
    assert len(out.read_text().splitlines()) == 26
    assert (tmp_path / "rmsd.png").stat().st_size > 5_000


def test_error_paths(tmp_path, pair3d):
    src, dst, _ = pair3d
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_text(a, src)
    write_text(b, dst)
    fail("align", tmp_path / "missing.txt", b, pattern="no such file")
    bad = tmp_path / "bad.txt"
    bad.write_text("x y z\n1 2 3\n4 five 6\n")
    fail("align", bad, b, pattern="bad.txt:3")
    short = tmp_path / "short.txt"
    write_text(short, src[:5])
    fail("align", short, b, pattern="5 fit atoms")
    nan = tmp_path / "nan.txt"
    write_text(nan, np.where(np.arange(36).reshape(12, 3) == 7, np.nan, src))
    fail("align", nan, b, pattern="nan.txt:4")
    unknown = tmp_path / "a.weird"
    unknown.write_text("1 2 3\n")
    fail("align", unknown, b, pattern="unknown format")
    fail("align", a, b, "-o", tmp_path / "no" / "such" / "dir" / "x.txt", pattern="cannot write")
    before = a.read_text()
    fail("align", a, b, "-o", a, pattern="would overwrite the input")
    assert a.read_text() == before
    run("align", a, b, "-o", a, "--force")
    assert a.read_text() != before
    negative = tmp_path / "w.txt"
    negative.write_text("\n".join(["1"] * 11 + ["-1"]))
    fail("align", b, b, "--weights", negative, pattern="negative")
    fail("rmsd", b, short, pattern="5 fit atoms")
    fail("align", a, b, "--select", "ca", pattern="PDB files only")
    # Nothing half-written: no temporary files left behind.
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_unwritable_output_leaves_nothing(tmp_path, pair3d):
    src, dst, _ = pair3d
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_text(a, src)
    write_text(b, dst)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root ignores permissions
            pytest.skip("running as root: permissions are not enforced")
        fail("align", a, b, "-o", locked / "out.txt", pattern="cannot write")
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("scene", ["lion-unicorn", "cubes", "plastic", "inverted"])
def test_simulate_scenes(tmp_path, scene):
    out = tmp_path / f"{scene}.gif"
    p = run("simulate", scene, "--steps", "20", "--every", "5", "--out", out)
    assert "particles" in p.stdout
    assert out.stat().st_size > 5_000
    image = pytest.importorskip("PIL.Image").open(out)
    assert image.n_frames == 5
    rows = (tmp_path / f"{scene}.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:6] == ["step", "time", "kinetic", "potential", "energy", "max_speed"]
    assert len(rows) == 21
    values = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert np.all(np.isfinite(values))
    # The energy column is the simulator's mechanical energy, gravity's potential included.
    from shapematch.scenes import SCENES

    sc = SCENES[scene]()
    for i in range(20):
        if sc.action is not None:
            sc.action(sc.world, i)
        sc.world.step(sc.dt)
        np.testing.assert_allclose(values[i, 4], sc.world.energy(sc.dt), rtol=1e-9, atol=1e-9)


def test_simulate_errors(tmp_path):
    fail("simulate", "--out", tmp_path / "x.avi", pattern=".gif or .mp4")
    fail("simulate", "--out", tmp_path / "missing" / "x.gif", pattern="does not exist")
    p = run("simulate", "nosuchscene", ok=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr


def test_scene_names_match_the_scenes():
    from shapematch.cli import SCENE_NAMES
    from shapematch.scenes import SCENES

    assert tuple(SCENES) == SCENE_NAMES


def test_every_body_is_named_in_the_legend():
    from shapematch.cli.simulate import BODY_LABELS, GROUND
    from shapematch.scenes import SCENES

    for name, scene in SCENES.items():
        world = scene().world
        assert len(BODY_LABELS[name]) == len(world.bodies), name
        # A scene with a ground has every particle above it at the start.
        if name in GROUND:
            assert world.positions[:, 1].min() >= GROUND[name], name


def test_procrustes_command(tmp_path):
    rng = np.random.default_rng(5)
    base = rng.standard_normal((9, 3))
    shapes = [
        rng.uniform(0.5, 2) * (base + 0.05 * rng.standard_normal((9, 3))) @ rotation(3, rng).T
        + rng.normal(0, 3, 3)
        for _ in range(6)
    ]
    traj = tmp_path / "traj.xyz"
    write_xyz(traj, shapes[:4])
    singles = [tmp_path / "a.txt", tmp_path / "b.npy"]
    write_text(singles[0], shapes[4])
    np.save(singles[1], shapes[5])
    files = [traj, *singles]
    stack = np.concatenate([read_points(f, all_frames=True).points for f in files])
    want = sm.procrustes(stack)
    out, fig = tmp_path / "aligned.npy", tmp_path / "fig.png"
    p = run("procrustes", *files, "-o", out, "--plot", fig)
    rows = p.stdout.strip().splitlines()
    assert rows[0] == "shape,source,frame,distance,centroid_size" and len(rows) == 7
    assert [r.split(",")[2] for r in rows[1:]] == ["0", "1", "2", "3", "0", "0"]
    np.testing.assert_allclose([float(r.split(",")[3]) for r in rows[1:]], want.distances)
    np.testing.assert_array_equal(np.load(out), want.aligned)
    assert fig.stat().st_size > 5_000
    assert f"6 shapes of 9 points, {want.iterations} iterations" in p.stderr
    report = json.loads(run("procrustes", *files, "--no-scale", "--json").stdout)
    rigid = sm.procrustes(stack, scale=False)
    np.testing.assert_allclose(report["consensus"], rigid.consensus)
    np.testing.assert_allclose(report["distances"], rigid.distances)
    assert report["distance"] == "size-and-shape" and report["frames"] == [0, 1, 2, 3, 0, 0]
    # Not converged: a one-line warning, and the result all the same.
    p = run("procrustes", *files, "--max-iter", "1", "--distance", "partial")
    assert "warning: procrustes did not converge in 1 iterations" in p.stderr


def test_align_icp(tmp_path):
    """--icp registers point sets of different sizes and orders; --json reports fitness,
    inlier_rmse and status, and -o writes the moved source."""
    rng = np.random.default_rng(5)
    src = rng.standard_normal((400, 3)) * [3.0, 2.0, 1.0]
    rot = rotation(3, rng)
    tgt = src[rng.permutation(400)[:300]] @ rot.T + [1.0, 2.0, 3.0]
    np.savetxt(tmp_path / "s.txt", src)
    np.save(tmp_path / "t.npy", tgt)
    p = run(
        "align",
        tmp_path / "s.txt",
        tmp_path / "t.npy",
        "--icp",
        "--starts",
        "32",
        "--max-distance",
        "0.5",
        "--json",
        "-o",
        tmp_path / "out.txt",
    )
    report = json.loads(p.stdout)
    fit = sm.icp(src, tgt, starts=32, max_distance=0.5)
    assert report["status"] == fit.status
    assert report["fitness"] == float(fit.fitness)
    assert report["inlier_rmse"] == float(fit.inlier_rmse)
    assert np.allclose(report["rotation"], fit.rotation)
    assert np.allclose(np.loadtxt(tmp_path / "out.txt"), fit.apply(src))
    text = run("align", tmp_path / "s.txt", tmp_path / "t.npy", "--icp", "--plane").stdout
    assert "fitness" in text and "status" in text


def test_align_icp_errors(tmp_path, pair3d):
    src, tgt, _ = pair3d
    np.savetxt(tmp_path / "s.txt", src)
    np.savetxt(tmp_path / "t.txt", tgt)
    fail("align", tmp_path / "s.txt", tmp_path / "t.txt", "--plane", pattern="need --icp")
    fail(
        "align",
        tmp_path / "s.txt",
        tmp_path / "t.txt",
        "--icp",
        "--reflection",
        pattern="--icp takes",
    )
    fail(
        "align",
        tmp_path / "s.txt",
        tmp_path / "t.txt",
        "--icp",
        "--plane",
        "--scale",
        pattern="--scale needs point-to-point ICP",
    )
    fail(
        "align",
        tmp_path / "s.txt",
        tmp_path / "t.txt",
        "--icp",
        "--max-distance",
        "0",
        pattern="max-distance",
    )
