"""The output rules: never overwrite an input, never leave a partial result, keep modes,
write symlinks through, refuse what is not a regular file, clean up on signals."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

CLI = [sys.executable, "-m", "shapematch"]


def run(*args, cwd=None, **kw):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd, **kw)


def refused(p, pattern):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert len(p.stderr.splitlines()) == 1 and pattern in p.stderr, p.stderr


@pytest.fixture
def pair(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.standard_normal((6, 3))
    src, tgt = tmp_path / "a.txt", tmp_path / "b.txt"
    np.savetxt(src, a)
    np.savetxt(tgt, a[:, ::-1] + 1)
    return src, tgt


def test_plot_is_checked_against_weights_also_through_a_symlink(tmp_path, pair):
    src, tgt = pair
    weights = tmp_path / "weights.pdf"  # a text file, whatever its name
    weights.write_text("1\n" * 6)
    before = weights.read_bytes()
    refused(run("align", src, tgt, "--weights", weights, "--plot", weights), "would overwrite")
    link = tmp_path / "fig.pdf"
    link.symlink_to(weights)
    refused(run("align", src, tgt, "--weights", weights, "--plot", link), "would overwrite")
    hard = tmp_path / "hard.pdf"
    os.link(weights, hard)
    refused(run("align", src, tgt, "--weights", weights, "-o", hard), "would overwrite")
    assert weights.read_bytes() == before and link.is_symlink()


def test_simulate_does_not_replace_an_unnamed_csv(tmp_path):
    csv = tmp_path / "results.csv"
    csv.write_text("mine\n")
    refused(run("simulate", "--steps", "2", "--out", tmp_path / "results.gif"), "--force")
    assert csv.read_text() == "mine\n" and not (tmp_path / "results.gif").exists()
    p = run("simulate", "--steps", "2", "--out", tmp_path / "results.gif", "--force")
    assert p.returncode == 0, p.stderr
    assert csv.read_text().startswith("step,")


def test_output_inside_an_input_store_is_refused(tmp_path):
    zarr = pytest.importorskip("zarr")
    store = tmp_path / "traj.zarr"
    z = zarr.open(str(store), mode="w", shape=(4, 5, 3), dtype="f8")
    z[:] = np.random.default_rng(1).standard_normal((4, 5, 3))
    ref = tmp_path / "t.npy"
    np.save(ref, np.asarray(z[0]))
    files = {p: p.read_bytes() for p in store.rglob("*") if p.is_file()}
    inside = next(iter(files))
    refused(run("rmsd", ref, store, "--dask", "-o", inside), "would overwrite the input")
    assert {p: p.read_bytes() for p in store.rglob("*") if p.is_file()} == files


def test_non_regular_targets_are_refused(tmp_path, pair):
    src, tgt = pair
    refused(run("align", src, tgt, "-o", "/dev/null"), "not a regular file")
    link = tmp_path / "null.txt"
    link.symlink_to("/dev/null")
    refused(run("align", src, tgt, "-o", link), "not a regular file")
    assert link.is_symlink() and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    fifo = tmp_path / "fifo.txt"
    os.mkfifo(fifo)
    refused(run("align", src, tgt, "-o", fifo, timeout=60), "not a regular file")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    refused(run("align", src, tgt, "-o", tmp_path), "is a folder")


def test_symlink_output_is_written_through_and_dash_is_stdout(tmp_path, pair):
    src, tgt = pair
    real = tmp_path / "real.txt"
    real.write_text("old\n")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    assert run("align", src, tgt, "-o", link).returncode == 0
    assert link.is_symlink() and len(real.read_text().splitlines()) == 6
    p = run("align", src, tgt, "-o", "-")
    assert p.returncode == 0 and p.stdout == real.read_text()
    assert "RMSD before" in p.stderr  # the report moves out of stdout's way


def test_all_or_nothing(tmp_path, pair):
    src, tgt = pair
    out = tmp_path / "out.txt"
    refused(run("align", src, tgt, "-o", out, "--plot", tmp_path / "nodir" / "f.png"), "nodir")
    # A figure failing while it is written (a format matplotlib does not know).
    p = run("align", src, tgt, "-o", out, "--plot", tmp_path / "f.nosuchformat")
    refused(p, "f.nosuchformat")
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.txt"]


def test_modes_follow_the_umask_and_replaced_files_keep_theirs(tmp_path, pair):
    src, tgt = pair
    new = tmp_path / "new.txt"
    old = os.umask(0o027)
    try:
        assert run("align", src, tgt, "-o", new, "--plot", tmp_path / "f.png").returncode == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(new.stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "f.png").stat().st_mode) == 0o640
    new.chmod(0o664)
    assert run("align", src, tgt, "-o", new).returncode == 0
    assert stat.S_IMODE(new.stat().st_mode) == 0o664


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_writing_leaves_no_temporary(tmp_path, sig):
    out = tmp_path / "anim.gif"
    # Long enough to write (2001 frames) that the signal lands while the temporary exists,
    # also on a loaded machine.
    cmd = [*CLI, "simulate", "--steps", "2000", "--every", "1", "--out", str(out)]
    # The default SIGINT disposition in the child, even where the tests run with SIGINT
    # ignored (a background job), which the child would inherit.
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not any(n.endswith(".tmp.gif") for n in os.listdir(tmp_path)):
        assert proc.poll() is None and time.monotonic() < deadline, "no temporary seen"
        time.sleep(0.005)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (143 if sig == signal.SIGTERM else 130), err
    assert "Traceback" not in err
    assert os.listdir(tmp_path) == []


def test_csv_labels_are_quoted_by_the_csv_module(tmp_path, pair):
    import csv

    src, _ = pair
    odd = tmp_path / 'a"b,c.txt'
    odd.write_bytes(src.read_bytes())
    p = run("rmsd", src, odd)
    rows = list(csv.reader(p.stdout.splitlines()))
    assert rows[1][1] == str(odd) and float(rows[1][2]) < 1e-12


def test_selection_rule_moves_every_atom(tmp_path):
    """--fit-select ca decides the fit; every atom is moved; --select is the RMSD's."""
    rng = np.random.default_rng(2)
    n = 12
    names = ["N", "CA", "C"] * (n // 3)
    pts = rng.standard_normal((n, 3)) * 3
    from reference import rotation

    moved = pts @ rotation(3, rng).T + [1, 2, 3]
    moved[0] += 0.5  # an N off: the fit on CA is not the fit on all atoms

    def pdb(path, xyz):
        path.write_text(
            "".join(
                f"ATOM  {i + 1:5d}  {nm:<3s} ALA A{i // 3 + 1:4d}    "
                f"{x:8.3f}{y:8.3f}{z:8.3f}  1.00  0.00           {nm[0]}\n"
                for i, (nm, (x, y, z)) in enumerate(zip(names, xyz))
            )
        )

    a, b, out = tmp_path / "a.pdb", tmp_path / "b.pdb", tmp_path / "out.pdb"
    pdb(a, pts)
    pdb(b, moved)
    import json

    p = run("align", a, b, "--fit-select", "ca", "-o", out, "--json")
    report = json.loads(p.stdout)
    assert (report["fit_atoms"], report["rmsd_atoms"]) == (4, 12)
    assert "fit on 4 atoms, RMSD on 12 atoms" in p.stderr
    from shapematch.io import read_points

    written = read_points(out).points
    # Bond lengths survive: every atom moved by the same rigid transform.
    for i in range(n - 1):
        assert np.linalg.norm(written[i + 1] - written[i]) == pytest.approx(
            np.linalg.norm(pts[i + 1] - pts[i]), abs=2e-3
        )
    all_atoms = np.sqrt(np.mean(np.sum((written - moved) ** 2, axis=1)))
    assert report["rmsd_after"] == pytest.approx(all_atoms, abs=2e-3)
    ca = json.loads(run("align", a, b, "--select", "ca", "--json").stdout)
    assert ca["rmsd_atoms"] == 4 and ca["rmsd_after"] < 1e-3
