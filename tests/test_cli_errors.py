"""A corpus of bad inputs and bad option combinations for every command. Each run gives
exit status 2 and exactly one line on stderr, no traceback, leaves every input byte for
byte as it was and leaves no stray file in the folder."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CLI = [sys.executable, "-m", "shapematch"]


def make_corpus(d: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.standard_normal((5, 3))
    np.savetxt(d / "t.txt", pts)
    np.savetxt(d / "t2.txt", pts[::-1])
    np.savetxt(d / "short.txt", pts[:4])
    np.save(d / "ref.npy", pts)
    np.save(d / "complex.npy", np.zeros((4, 5, 3), complex))
    np.save(d / "four.npy", np.zeros((2, 2, 5, 3)))
    np.savez(d / "archive.npz", a=pts)
    os.rename(d / "archive.npz", d / "renamed.npy")
    (d / "nan.txt").write_text("1 2 3\n4 nan 6\n7 8 9\n1 1 1\n0 0 1\n")
    (d / "bad.txt").write_text("x y z\n1 2 3\n4 five 6\n")
    (d / "four.txt").write_text("1 2 3 4\n")
    (d / "neg.xyz").write_text("-1\ncomment\n")
    (d / "early.xyz").write_text("4\ncomment\nC 0 0 0\n")
    (d / "short.pdb").write_text("ATOM  \n")  # gemmi's message spans two lines
    (d / "cols.pdb").write_text(
        "ATOM      1  CA  ALA A   1      abcdefgh   0.000   0.000  1.00  0.00           C\n"
    )
    (d / "w2.txt").write_text("1 2\n3 4\n5 6\n7 8\n9 0\n")
    (d / "empty.txt").write_text("")
    (d / "w3.txt").write_text("1\n2\n3\n")
    (d / "neg_w.txt").write_text("1\n1\n1\n1\n-1\n")
    (d / "a.weird").write_text("1 2 3\n")
    (d / "binary.txt").write_bytes(b"\xff\xfe\x00\x01")
    (d / "bad.ply").write_text("ply\nformat ascii 1.0\nelement face 0\nend_header\n")
    (d / "dangling.csv").symlink_to("/nonexistent/x.csv")
    (d / "sub").mkdir()
    (d / "traj.zarr").mkdir()
    (d / "traj.zarr" / "zarr.json").write_text("{}")


CASES = [
    # Click's own usage errors, as one line.
    (["align", "sub", "t.txt"], "is a directory"),
    (["align", "t.txt"], "Missing argument 'TARGET'"),
    (["align", "t.txt", "t2.txt", "--frame", "x"], "not a valid integer"),
    (["align", "t.txt", "t2.txt", "--select", "cb"], "selection 'cb': point files take"),
    (["align", "t.txt", "t2.txt", "--nope"], "No such option"),
    (["rmsd", "t.txt"], "Missing argument 'FRAMES...'"),
    (["simulate", "nosuchscene"], "nosuchscene"),
    (["simulate", "--steps", "0"], "--steps"),
    (["demo", "--out", "t.txt"], "is a file"),
    (["nosuchcommand"], "No such command"),
    # Bad inputs.
    (["align", "missing.txt", "t.txt"], "missing.txt: no such file"),
    (["align", "bad.txt", "t.txt"], "bad.txt:3"),
    (["align", "four.txt", "t.txt"], "four.txt:1"),
    (["align", "binary.txt", "t.txt"], "binary.txt: not a UTF-8 text file"),
    (["align", "short.txt", "t.txt"], "4 fit atoms"),
    (["rmsd", "t.txt", "nan.txt"], "nan.txt:2: coordinate is NaN"),
    (["align", "nan.txt", "t.txt"], "nan.txt:2: coordinate is NaN"),
    (["align", "neg.xyz", "t.txt"], "neg.xyz:1: expected an atom count"),
    (["align", "early.xyz", "t.txt"], "early.xyz:1"),
    (["align", "renamed.npy", "t.txt"], "renamed.npy: an .npz archive"),
    (["align", "complex.npy", "t.txt"], "complex128"),
    (["align", "four.npy", "t.txt"], "expected shape"),
    (["align", "short.pdb", "t.txt"], "short.pdb: not a readable PDB file"),
    (["align", "cols.pdb", "t.txt"], "cols.pdb:1: coordinates in columns 31-54"),
    (["align", "bad.ply", "t.txt"], "bad.ply: not a readable PLY file"),
    (["align", "a.weird", "t.txt"], "unknown format '.weird'"),
    (["rmsd", "t.txt", "traj.zarr"], "traj.zarr: a Zarr store is read with --dask"),
    # Weights.
    (["align", "t.txt", "t2.txt", "--weights", "w2.txt"], "w2.txt: expected one weight"),
    (["align", "t.txt", "t2.txt", "--weights", "empty.txt"], "empty.txt: no weights"),
    (["align", "t.txt", "t2.txt", "--weights", "w3.txt"], "w3.txt: 3 weights for 5"),
    (["align", "t.txt", "t2.txt", "--weights", "neg_w.txt"], "negative"),
    (["align", "t.txt", "t2.txt", "--weights", "nope.txt"], "nope.txt: no such file"),
    # Frames and selections.
    (["align", "t.txt", "t2.txt", "--frame", "1"], "t.txt: frame 1 out of range"),
    (["align", "t.txt", "t2.txt", "--target-frame", "-1"], "frame -1 out of range"),
    (["align", "t.txt", "t2.txt", "--select", "ca"], "applies to PDB files only"),
    (["align", "t.txt", "t2.txt", "--fit-select", "ca"], "applies to PDB files only"),
    (["rmsd", "t.txt", "t2.txt", "--select", "ca"], "applies to PDB files only"),
    # Outputs.
    (["align", "t.txt", "t2.txt", "-o", "t.txt"], "would overwrite the input"),
    (["align", "t.txt", "t2.txt", "-o", "t2.txt"], "would overwrite the input"),
    (["align", "t.txt", "t2.txt", "--plot", "t2.txt"], "would overwrite the input"),
    (["align", "t.txt", "t2.txt", "-o", "x.txt", "--plot", "x.txt"], "the same file"),
    (["align", "t.txt", "t2.txt", "-o", "no/such/x.txt"], "does not exist"),
    (["align", "t.txt", "t2.txt", "-o", "sub"], "is a folder"),
    (["rmsd", "t.txt", "t2.txt", "-o", "dangling.csv"], "a link to /nonexistent/x.csv, whose"),
    (["align", "t.txt", "t2.txt", "-o", "/dev/null"], "not a regular file"),
    (["align", "t.txt", "t2.txt", "-o", "-", "--json"], "both write to standard output"),
    (["align", "t.txt", "t2.txt", "--plot", "-"], "cannot go to stdout"),
    (["rmsd", "t.txt", "t2.txt", "-o", "t2.txt"], "would overwrite the input"),
    (["rmsd", "t.txt", "t2.txt", "--plot", "f.nosuchformat"], "f.nosuchformat"),
    # rmsd with --dask.
    (["rmsd", "ref.npy", "complex.npy", "--dask"], "complex.npy: expected real coordinates"),
    (["rmsd", "ref.npy", "four.npy", "--dask"], "has shape"),
    (["rmsd", "ref.npy", "t.txt", "--dask"], "--dask reads .zarr stores and .npy files"),
    (["rmsd", "ref.npy", "ref.npy", "t.txt", "--dask"], "one FRAMES input"),
    (["rmsd", "ref.npy", "missing.zarr", "--dask"], "missing.zarr: no such file"),
    (["rmsd", "ref.npy", "traj.zarr", "--dask", "-o", "traj.zarr/zarr.json"], "would overwrite"),
    (["rmsd", "ref.npy", "ref.npy", "--scheduler", "x:1"], "--scheduler needs --dask"),
    # procrustes.
    (["procrustes"], "Missing argument 'FILES...'"),
    (["procrustes", "t.txt"], "at least 2 shapes, got 1"),
    (["procrustes", "t.txt", "short.txt"], "short.txt has 4 points of dimension 3"),
    (["procrustes", "t.txt", "nan.txt"], "nan.txt:2: coordinate is NaN"),
    (["procrustes", "t.txt", "t2.txt", "-o", "x.txt"], "written as one .npy array"),
    (["procrustes", "ref.npy", "t.txt", "-o", "ref.npy"], "would overwrite the input"),
    (["procrustes", "t.txt", "t2.txt", "--json", "-o", "-"], "both write to standard output"),
    (["procrustes", "t.txt", "t2.txt", "--no-scale", "--distance", "partial"], "--no-scale"),
    (["procrustes", "t.txt", "t2.txt", "--distance", "euclid"], "--distance"),
    (["procrustes", "t.txt", "t2.txt", "--max-iter", "0"], "--max-iter"),
    (["procrustes", "t.txt", "t2.txt", "--tol", "-1"], "--tol"),
    (["procrustes", "t.txt", "t2.txt", "--weights", "w3.txt"], "w3.txt: 3 weights for 5"),
    (["procrustes", "t.txt", "t2.txt", "--weights", "neg_w.txt"], "weights[4] is negative"),
    (["procrustes", "t.txt", "t2.txt", "--plot", "t2.txt"], "would overwrite the input"),
    # simulate.
    (["simulate", "--out", "x.avi"], ".gif or .mp4"),
    (["simulate", "--out", "no/x.gif"], "does not exist"),
    (["simulate", "--out", "t.gif"], "t.csv exists"),
]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("corpus")
    make_corpus(d)
    (d / "t.csv").write_text("not the simulator's\n")
    return d


def snapshot(d: Path) -> dict[str, str]:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
        for p in sorted(d.rglob("*"))
    }


@pytest.mark.parametrize(("args", "pattern"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_exit_2_and_touches_nothing(corpus, args, pattern):
    before = snapshot(corpus)
    p = subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=corpus, timeout=120)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    assert len(p.stderr.splitlines()) == 1, p.stderr
    assert pattern in p.stderr, p.stderr
    assert snapshot(corpus) == before
