"""What every command must survive (ARCHITECTURE.md): a fault matrix over the command line's
own registry, ``shapematch.cli.main.commands``.

Every command has rows in ``ROWS`` (``test_every_command_has_rows`` fails for a new command
without them): one successful invocation per output format it writes, with the inputs it
reads named as ``{slots}``. From them:

- **output faults**, every row: the file system full (a file-size limit in a subprocess:
  writes fail with EFBIG, as Python ignores SIGXFSZ), the target folder read-only (creating
  the temporary fails with EACCES, as the system does for a read-only folder; the tests may
  run as root, whom permissions do not stop), SIGINT and SIGTERM as the outputs are renamed
  into place: exit 2 (130, 143 for the signals) with one line on stderr, and the folder
  byte for byte as it was (every earlier output intact, no temporary left);
- **input classes**, every row × every input slot: an empty file, a truncated one and a
  topology without coordinates in its place give exit 2 and one line, or (a truncated
  trajectory that still holds whole frames) success, never a traceback; a NaN in a frame
  past the first chunk is named by file, frame and atom; a selection matching nothing is
  one line;
- **clean success**: every row succeeds with no warning and no traceback on stderr;
- **the API**: ``superpose``, ``rmsf`` and ``average_structure`` over the numeric classes of
  ``tests/test_ranges.py`` (the other functions have theirs beside their own tests).
"""

from __future__ import annotations

import errno
import gc
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import gemmi
import MDAnalysis as mda
import numpy as np
import pytest
from click.testing import CliRunner
from MDAnalysisTests.datafiles import DCD, PSF
from test_ranges import DTYPES, MAX_OFFSET_EXP, SCALE_EXPS, grid_points

import shapematch as sm
from reference import umeyama
from shapematch.cli import _output, main

#: Per command, its successful invocations: the arguments with ``{slot}`` for each input
#: (a file of the fixture's folder) and ``{out}`` for the output whose format is the row's.
ROWS: dict[str, list[tuple[str, ...]]] = {
    "demo": [("demo", "--out", "{out:demo}")],
    "align": [
        ("align", "{src:a.txt}", "{tgt:b.txt}", "-o", "{out:.txt}"),
        ("align", "{src:a.npy}", "{tgt:b.npy}", "-o", "{out:.npy}"),
        ("align", "{src:a.xyz}", "{tgt:b.xyz}", "-o", "{out:.xyz}"),
        ("align", "{src:a.ply}", "{tgt:b.ply}", "-o", "{out:.ply}"),
        ("align", "{src:a.obj}", "{tgt:b.obj}", "-o", "{out:.obj}"),
        ("align", "{src:ref.pdb}", "{tgt:frame.pdb}", "-o", "{out:.pdb}"),
        ("align", "{src:a.txt}", "{tgt:b.txt}", "--plot", "{out:.png}"),
        ("align", "{src:ref.cif}", "{tgt:frame.cif}", "-o", "{out:.cif}"),
        ("align", "{src:ref.gro}", "{tgt:frame.gro}", "-o", "{out:.gro}"),
    ],
    "rmsd": [
        ("rmsd", "{ref:ref.pdb}", "{frames:traj.dcd}", "-o", "{out:.csv}"),
        ("rmsd", "{ref:ref.pdb}", "{frames:traj.xtc}", "--plot", "{out:.png}"),
        ("rmsd", "{ref:a.xyz}", "{frames:frames.xyz}", "-o", "{out:.csv}"),
    ],
    "rmsd-matrix": [
        ("rmsd-matrix", "{frames:traj.dcd}", "--top", "{top:ref.pdb}", "-o", "{out:.npy}"),
        ("rmsd-matrix", "{frames:traj.xtc}", "--top", "{top:ref.pdb}", "-o", "{out:.zarr}"),
    ],
    "superpose": [
        ("superpose", "{ref:ref.pdb}", "{frames:traj.dcd}", "-o", "{out:.dcd}"),
        ("superpose", "{ref:ref.pdb}", "{frames:traj.dcd}", "-o", "{out:.xtc}"),
        ("superpose", "{ref:ref.pdb}", "{frames:traj.trr}", "-o", "{out:.trr}"),
        ("superpose", "{ref:ref.pdb}", "{frames:traj.xtc}", "-o", "{out:.pdb}"),
        ("superpose", "{ref:ref.pdb}", "{frames:traj.dcd}", "-o", "{out:.npy}"),
    ],
    "rmsf": [("rmsf", "{frames:traj.dcd}", "--top", "{top:ref.pdb}", "-o", "{out:.csv}")],
    "procrustes": [
        ("procrustes", "{a:a.txt}", "{b:b.txt}", "{c:c.txt}", "-o", "{out:.npy}"),
        ("procrustes", "{a:a.txt}", "{b:b.txt}", "{c:c.txt}", "--plot", "{out:.png}"),
        ("procrustes", "{a:ref.cif}", "{b:frame.gro}", "{c:frame.pdb}", "-o", "{out:.npy}"),
    ],
    "simulate": [("simulate", "cubes", "--steps", "2", "--every", "1", "--out", "{out:.gif}")],
}

_SLOT = re.compile(r"\{(\w+):([^}]*)\}")
FRAMES, ATOMS = 30, 3341  # every atom of the PSF/DCD protein: outputs well above the limit


def row_id(row: tuple[str, ...]) -> str:
    return " ".join(_SLOT.sub(lambda m: m.group(2), a) for a in row)


ALL_ROWS = [r for rows in ROWS.values() for r in rows]
IDS = [row_id(r) for r in ALL_ROWS]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Inputs of every format, small enough to be quick and big enough that every output
    is larger than the file-size limit of the full-disk rows."""
    d = tmp_path_factory.mktemp("faults")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(PSF, DCD)
        u.atoms.write(d / "ref.pdb")
        u.atoms.write(d / "ref.gro")
        u.trajectory[5]
        u.atoms.write(d / "frame.pdb")
        u.atoms.write(d / "frame.gro")
        for name in ("ref", "frame"):
            structure = gemmi.read_structure(str(d / f"{name}.pdb"))
            structure.setup_entities()
            structure.make_mmcif_document().write_file(str(d / f"{name}.cif"))
        for suffix in (".dcd", ".xtc", ".trr"):
            with mda.Writer(str(d / f"traj{suffix}"), ATOMS) as w:
                for _ in u.trajectory[:FRAMES]:
                    w.write(u.atoms)
        # A NaN at frame 5, atom 4 (a CA): past the first chunk of --chunk 2.
        with mda.Writer(str(d / "nan.dcd"), ATOMS) as w:
            for ts in u.trajectory[:FRAMES]:
                if ts.frame == 5:
                    ts.positions[4, 1] = np.nan
                w.write(u.atoms)
        # Read once, so that MDAnalysis's offset caches exist before any limit applies.
        mda.Universe(str(d / "ref.pdb"), str(d / "traj.xtc"), str(d / "traj.trr"))
    shutil.copy(PSF, d / "top.psf")
    rng = np.random.default_rng(7)
    pts = rng.standard_normal((1000, 3))
    turned = pts @ np.linalg.qr(rng.standard_normal((3, 3)))[0] + 1
    for name, p in (("a", pts), ("b", turned), ("c", turned[:, ::-1] * 2 - 1)):
        np.savetxt(d / f"{name}.txt", p)
        np.save(d / f"{name}.npy", p)
        (d / f"{name}.xyz").write_text(
            f"{len(p)}\nmade by the fault tests\n"
            + "".join(f"C {x:.10f} {y:.10f} {z:.10f}\n" for x, y, z in p)
        )
        (d / f"{name}.obj").write_text("".join(f"v {x:.10f} {y:.10f} {z:.10f}\n" for x, y, z in p))
        header = (
            f"ply\nformat ascii 1.0\nelement vertex {len(p)}\nproperty float x\n"
            "property float y\nproperty float z\nend_header\n"
        )
        (d / f"{name}.ply").write_text(header + "".join(f"{x} {y} {z}\n" for x, y, z in p))
    (d / "frames.xyz").write_text((d / "b.xyz").read_text() * 20)
    # Warm the caches a first import writes (fonts), which the file-size limit would stop.
    import matplotlib.pyplot  # noqa: F401

    return d


def expand(row: tuple[str, ...], d: Path, out: Path, **swap: str) -> list[str]:
    """The row's arguments in folder ``d``, the output at ``out``, input slots replaced by
    the files ``swap`` names."""

    def one(m: re.Match) -> str:
        slot, value = m.groups()
        if slot == "out":
            return str(out)
        return str(d / swap.get(slot, value))

    return [_SLOT.sub(one, a) for a in row]


def out_name(row: tuple[str, ...]) -> str:
    spec = next(m.group(2) for a in row for m in _SLOT.finditer(a) if m.group(1) == "out")
    return spec if not spec.startswith(".") else f"result{spec}"


def input_slots(row: tuple[str, ...]) -> dict[str, str]:
    return {m.group(1): m.group(2) for a in row for m in _SLOT.finditer(a) if m.group(1) != "out"}


def snapshot(d: Path) -> dict[str, str]:
    """Every file's digest, but MDAnalysis's caches of trajectory offsets, which it rewrites
    as it reads."""
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/"
        for p in sorted(d.rglob("*"))
        if not p.name.endswith(("_offsets.npz", "_offsets.lock"))
    }


def work_folder(data: Path, tmp_path: Path, row: tuple[str, ...]) -> tuple[Path, Path]:
    """A copy of the inputs and an earlier output (a store: none, it is never replaced)."""
    d = tmp_path / "w"
    shutil.copytree(data, d, symlinks=True)
    out = d / out_name(row)
    if out.suffix not in ("", ".zarr"):
        out.write_bytes(b"an earlier output, which a failed run must leave as it was\n")
    elif not out.suffix:
        out.mkdir()
        for name in ("unicorn_onto_lion_rigid.png", "unicorn_onto_lion_similarity.svg"):
            (out / name).write_bytes(b"an earlier figure\n")
    return d, out


def invoke(args: list[str], cwd: Path):
    """The command in-process; warnings and unraisable exceptions (a reader's ``__del__``)
    are recorded rather than printed, and returned with the result."""
    unraisable: list[str] = []
    old_hook, old_term = sys.unraisablehook, signal.getsignal(signal.SIGTERM)
    sys.unraisablehook = lambda u: unraisable.append(f"{u.exc_type.__name__}: {u.exc_value}")
    here = os.getcwd()
    try:
        os.chdir(cwd)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = CliRunner().invoke(main, args)
            gc.collect()
    finally:
        os.chdir(here)
        sys.unraisablehook = old_hook
        signal.signal(signal.SIGTERM, old_term)
    return result, [str(w.message) for w in caught], unraisable


def assert_one_line_failure(result, code=2, pattern=""):
    err = result.stderr
    assert result.exit_code == code, (result.exit_code, result.output, result.exception)
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in result.output
    assert pattern in err, err


def test_every_command_has_rows():
    assert set(ROWS) == set(main.commands), "commands without fault rows, or rows without one"


@pytest.mark.parametrize("row", ALL_ROWS, ids=IDS)
def test_success_is_clean(data, tmp_path, row):
    d, out = work_folder(data, tmp_path, row)
    result, caught, unraisable = invoke(expand(row, d, out), d)
    assert result.exit_code == 0, (result.output, result.exception)
    assert not caught, caught
    assert not unraisable, unraisable
    assert "Traceback" not in result.output and "Warning" not in result.stderr, result.stderr
    leftovers = [p.name for p in d.iterdir() if ".tmp" in p.name]
    assert not leftovers, leftovers


@pytest.mark.parametrize("row", ALL_ROWS, ids=IDS)
def test_full_disk_fails_cleanly(data, tmp_path, row):
    d, out = work_folder(data, tmp_path, row)
    before = snapshot(d)
    limit = 512  # below every row's output

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.run(
        [sys.executable, "-m", "shapematch", *expand(row, d, out)],
        capture_output=True,
        text=True,
        cwd=d,
        preexec_fn=limited,
        timeout=300,
    )
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(proc.stderr.splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "cannot write" in proc.stderr, proc.stderr
    assert snapshot(d) == before


@pytest.mark.parametrize("row", ALL_ROWS, ids=IDS)
def test_read_only_folder_fails_cleanly(data, tmp_path, row, monkeypatch):
    d, out = work_folder(data, tmp_path, row)
    before = snapshot(d)
    target = os.path.realpath(out.parent if out.suffix else out)

    def refuse(real, position):
        def make(*args, **kw):  # dir by position or by name
            folder = kw.get("dir", args[position] if len(args) > position else None)
            if folder is not None and os.path.realpath(folder) == target:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), folder)
            return real(*args, **kw)

        return make

    for name, position in (("mkstemp", 2), ("mkdtemp", 2), ("TemporaryFile", 6)):
        monkeypatch.setattr(tempfile, name, refuse(getattr(tempfile, name), position))
    result, _, _ = invoke(expand(row, d, out), d)
    assert_one_line_failure(result, pattern="Permission denied")
    assert snapshot(d) == before


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("row", ALL_ROWS, ids=IDS)
def test_a_signal_before_the_rename_leaves_everything_as_it_was(
    data, tmp_path, row, sig, monkeypatch
):
    d, out = work_folder(data, tmp_path, row)
    before = snapshot(d)
    real_replace = os.replace

    def interrupted(src, dst, **kw):
        if os.path.dirname(os.path.realpath(dst)) in (str(d), os.path.realpath(out)):
            signal.raise_signal(sig)
        return real_replace(src, dst, **kw)

    monkeypatch.setattr(_output.os, "replace", interrupted)
    # Python's own SIGINT handler, also where the tests run with SIGINT ignored (a background
    # job starts Python so, and Python then leaves it ignored).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        result, _, _ = invoke(expand(row, d, out), d)
    finally:
        signal.signal(signal.SIGINT, previous)
    code = 128 + sig
    assert result.exit_code == code, (result.exit_code, result.output, result.exception)
    assert len(result.stderr.splitlines()) <= 1 and "Traceback" not in result.output
    assert snapshot(d) == before


KINDS = ("empty", "truncated", "topology-only")
INPUT_ROWS = [
    (row, slot, kind)
    for row in ALL_ROWS
    for slot in input_slots(row)
    for kind in KINDS
    if not (kind == "topology-only" and row[0] == "demo")
]


@pytest.mark.parametrize(
    ("row", "slot", "kind"),
    INPUT_ROWS,
    ids=[f"{row_id(r)} [{s}: {k}]" for r, s, k in INPUT_ROWS],
)
def test_broken_inputs_are_one_line(data, tmp_path, row, slot, kind):
    d, out = work_folder(data, tmp_path, row)
    good = d / input_slots(row)[slot]
    bad = d / f"bad_{good.stem}{good.suffix}"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "truncated":
        raw = good.read_bytes()
        bad.write_bytes(raw[: len(raw) // 2 + 1])
    else:
        bad = d / "top.psf"
    before = snapshot(d)
    result, caught, unraisable = invoke(expand(row, d, out, **{slot: bad.name}), d)
    assert not unraisable, unraisable
    assert "Traceback" not in result.output
    if kind == "truncated" and result.exit_code == 0:
        return  # a trajectory cut after whole frames reads as its first frames
    molecular = input_slots(row)[slot].endswith(".pdb")
    if kind == "topology-only" and slot in ("ref", "top") and molecular and row[0] != "align":
        # The FRAMES' topology: as --top, or as REFERENCE, whose frame is then theirs.
        assert result.exit_code == 0 and not caught, (result.output, caught)
        return
    assert_one_line_failure(result)
    assert snapshot(d) == before


NAN_ROWS = [r for r in ALL_ROWS if any(a.startswith("{frames:traj.") for a in r)]


@pytest.mark.parametrize("row", NAN_ROWS, ids=[row_id(r) for r in NAN_ROWS])
def test_nan_past_the_first_chunk_is_named_by_file_frame_and_atom(data, tmp_path, row):
    d, out = work_folder(data, tmp_path, row)
    before = snapshot(d)
    args = [*expand(row, d, out, frames="nan.dcd"), "--chunk", "2"]
    result, _, _ = invoke(args, d)
    assert_one_line_failure(result, pattern=f"{d / 'nan.dcd'}: frame 5, atom 4: NaN")
    assert snapshot(d) == before


def test_nan_in_the_reference_is_blamed_on_the_reference(data, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(data, d)
    args = ["rmsd", str(d / "nan.dcd"), str(d / "traj.dcd"), "--top", str(d / "ref.pdb")]
    result, _, _ = invoke([*args, "--ref-frame", "5"], d)
    assert_one_line_failure(result, pattern=f"{d / 'nan.dcd'}: frame 5, atom 4: NaN")


SELECT_ROWS = [
    r
    for r in ALL_ROWS
    if r[0] in ("rmsd", "rmsd-matrix", "superpose", "rmsf") or "{src:ref.cif}" in r
]


@pytest.mark.parametrize("select", ["name NOSUCH", ""])
@pytest.mark.parametrize("row", SELECT_ROWS, ids=[row_id(r) for r in SELECT_ROWS])
def test_a_selection_of_nothing_is_one_line(data, tmp_path, row, select):
    d, out = work_folder(data, tmp_path, row)
    before = snapshot(d)
    result, caught, _ = invoke([*expand(row, d, out), "--select", select], d)
    assert_one_line_failure(result, pattern="selection")
    assert not caught, caught
    assert snapshot(d) == before


def test_the_topology_of_the_frames_as_reference_is_their_frame(data, tmp_path):
    """REFERENCE a topology without coordinates: the reference is frame --ref-frame of the
    FRAMES (MDAnalysis's ``RMSD(u)``)."""
    from MDAnalysis.analysis import rms

    result, caught, _ = invoke(["rmsd", PSF, DCD, "--ref-frame", "3", "--json"], tmp_path)
    assert result.exit_code == 0, result.output
    assert not caught, caught
    got = [f["rmsd"] for f in json.loads(result.stdout)["frames"]]
    u = mda.Universe(PSF, DCD)
    want = rms.RMSD(u, u, ref_frame=3).run().results.rmsd[:, 2]
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert got[3] == 0


@pytest.mark.parametrize(
    "args",
    [["rmsf", PSF], ["rmsd-matrix", PSF, "-o", "m.npy"], ["superpose", PSF, PSF, "-o", "x.dcd"]],
    ids=["rmsf", "rmsd-matrix", "superpose"],
)
def test_a_topology_alone_is_no_coordinates(tmp_path, args):
    result, _, _ = invoke(args, tmp_path)
    assert_one_line_failure(result, pattern="a topology without coordinates")
    assert not list(tmp_path.iterdir())


# --- the API: the trajectory functions over the numeric classes of test_ranges.py --------


def _frames(d: int) -> tuple[np.ndarray, np.ndarray]:
    """A reference and five frames: the reference with grid noise, each turned by its own
    rotation and moved; exact in either dtype at any power-of-two scale."""
    rng = np.random.default_rng(40 + d)
    ref = grid_points(rng, 9, d)
    frames = []
    for k in range(5):
        noisy = ref + rng.integers(-2, 3, ref.shape) / 32
        turn = np.eye(d)[:, np.roll(np.arange(d), k)] * (-1) ** k
        if np.linalg.det(turn) < 0:
            turn[:, 0] *= -1
        frames.append(noisy @ turn.T + rng.integers(-4, 5, d) / 4)
    return np.array(frames), ref


def _superposed(frames: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The float64 reference: each frame moved by NumPy's Kabsch onto ``ref``."""
    out = []
    for f in frames:
        r, t, c, _ = umeyama(f, ref)
        out.append(c * f @ r.T + t)
    return np.array(out)


def _rmsf(moved: np.ndarray) -> np.ndarray:
    dev = moved - moved.mean(axis=0)
    return np.sqrt((dev**2).sum(axis=-1).mean(axis=0))


API_ROWS = {
    # name: (call on frames and reference, reference result at unit scale and no offset,
    #        whether the result moves with the offset)
    "superpose": (lambda f, r: sm.superpose(f, r).coordinates, _superposed, True),
    "rmsf": (lambda f, r: sm.rmsf(f, reference=r), lambda f, r: _rmsf(_superposed(f, r)), False),
    "average_structure": (
        lambda f, r: sm.average_structure(f, reference=r).positions,
        lambda f, r: _superposed(f, r).mean(axis=0),
        True,
    ),
}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("name", sorted(API_ROWS))
def test_trajectory_functions_over_the_range(name, dtype, d):
    """At offsets to 2^40 (2^16 in float32) times the spread and scales over the dtype's
    range: the float64 result at unit scale, scaled and moved, to 100 ε of the offset plus
    the spread (the inputs' own rounding)."""
    call, want_of, moves = API_ROWS[name]
    frames, ref = _frames(d)
    want = want_of(frames, ref)
    eps = float(np.finfo(dtype).eps)
    cases = [(2.0**k, 1.0) for k in range(0, MAX_OFFSET_EXP[dtype] + 1, 8)]
    cases += [(0.0, 2.0**e) for e in SCALE_EXPS[dtype]]
    for offset, scale in cases:
        shift = offset * np.array([1.0, -0.5, 0.25][:d])
        f = (frames * scale + shift).astype(dtype)
        r = (ref * scale + shift).astype(dtype)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            got = np.asarray(call(f, r), dtype=np.float64)
        expected = want * scale + (shift if moves else 0)
        bound = 100 * eps * (np.abs(shift).max() + 4 * scale)
        err = np.abs(got - expected).max()
        assert err <= bound, f"{name} offset {offset:g} scale {scale:g}: {err:g} > {bound:g}"


@pytest.mark.parametrize("chunk", ["0", "1", "7", str(2**62), str(2**64)])
def test_chunk_sizes_bound_nothing_but_memory(data, tmp_path, chunk):
    """--chunk 0 is refused; from 1 to far past any integer type it gives the same numbers
    (a chunk never holds more frames than the file has)."""
    d = data
    base = ["rmsd", str(d / "ref.pdb"), str(d / "traj.dcd"), "--select", "ca", "--json"]
    result, caught, _ = invoke([*base, "--chunk", chunk], tmp_path)
    if int(chunk) < 1:
        assert_one_line_failure(result, pattern="--chunk")
        return
    assert result.exit_code == 0 and not caught, (result.output, caught)
    want, _, _ = invoke(base, tmp_path)
    assert result.stdout == want.stdout
