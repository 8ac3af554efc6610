"""Structures and trajectories end to end, against MDAnalysis's own numbers on its own data
(MDAnalysisTests, a dev requirement: a missing package fails here, it never skips)."""

from __future__ import annotations

import csv
import io
import json
import tracemalloc
import warnings
from pathlib import Path

import MDAnalysis as mda
import numpy as np
import pytest
from click.testing import CliRunner
from MDAnalysis.analysis import align, rms
from MDAnalysisTests.datafiles import (
    DCD,
    GRO,
    NCDF,
    PSF,
    TRR,
    XTC,
    PDB_full,
    PDB_multiframe,
    PDB_small,
    PFncdf_Top,
    PFncdf_Trj,
    PRMncdf,
    rmsfArray,
)

import shapematch as sm
import shapematch.md as smd
from shapematch.cli import main
from shapematch.io import read_points

PDBX = str(Path(PSF).parent / "4x8u.pdbx")
CA = smd.ALIASES["ca"]

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")


def cli(*args, ok=True):
    result = CliRunner().invoke(main, [str(a) for a in args])
    if ok:
        assert result.exit_code == 0, result.output
    else:
        assert result.exit_code == 2, result.output
        assert len(result.stderr.splitlines()) == 1, result.stderr
        assert "Traceback" not in result.output
    return result


def table(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def frames_of(u, idx=None) -> np.ndarray:
    atoms = u.atoms if idx is None else u.atoms[idx]
    return np.stack([atoms.positions.copy() for _ in u.trajectory])


def test_rmsd_fit_and_measurement_selections_match_mdanalysis():
    """Fit on CA, RMSD on the backbone: MDAnalysis's RMSD with groupselections."""
    rows = table(cli("rmsd", PDB_small, DCD, "--top", PSF, "--fit-select", "ca",
                     "--select", "backbone").stdout)  # fmt: skip
    u, ref = mda.Universe(PSF, DCD), mda.Universe(PDB_small)
    want = rms.RMSD(u, ref, select=CA, groupselections=[smd.ALIASES["backbone"]]).run()
    got = np.array([float(r["rmsd"]) for r in rows])
    np.testing.assert_allclose(got, want.results.rmsd[:, 3], atol=1e-6)
    np.testing.assert_allclose([float(r["time"]) for r in rows], want.results.rmsd[:, 1])
    assert [int(r["frame"]) for r in rows] == list(range(98))
    assert {(r["fit_atoms"], r["rmsd_atoms"]) for r in rows} == {("214", "855")}
    # The backbone alias is MDAnalysis's own backbone on a plain protein.
    assert len(u.select_atoms("backbone")) == 855


def test_no_fit_ref_frame_and_mass_weights():
    u = mda.Universe(PSF, DCD)
    report = json.loads(cli("rmsd", DCD, DCD, "--top", PSF, "--ref-frame", 5, "--select", "ca",
                            "--no-fit", "--json").stdout)  # fmt: skip
    ca = u.select_atoms(CA)
    u.trajectory[5]
    ref = ca.positions.copy()
    want = [rms.rmsd(ca.positions, ref, superposition=False, center=False) for _ in u.trajectory]
    np.testing.assert_allclose([f["rmsd"] for f in report["frames"]], want, atol=1e-9)
    assert report["frames"][5]["rmsd"] == 0 and not report["fit"]
    rows = table(cli("rmsd", DCD, DCD, "--top", PSF, "--select", "backbone",
                     "--mass-weighted").stdout)  # fmt: skip
    bb = smd.ALIASES["backbone"]
    want = rms.RMSD(u, u, select=bb, weights="mass").run().results.rmsd[:, 2]
    np.testing.assert_allclose([float(r["rmsd"]) for r in rows], want, atol=1e-6)


def test_rmsf_as_given_is_the_shipped_mdanalysis_rmsf():
    """adk_oplsaa_CA_rmsf.npy: MDAnalysis's RMSF of the CA atoms of GRO/XTC, no fit."""
    want = np.load(rmsfArray)
    rows = table(cli("rmsf", XTC, "--top", GRO, "--no-superpose").stdout)
    np.testing.assert_allclose([float(r["rmsf"]) for r in rows], want, atol=1e-6)
    assert (rows[0]["resid"], rows[0]["resname"], rows[0]["name"]) == ("1", "MET", "CA")
    u = mda.Universe(GRO, XTC)
    got = sm.rmsf(frames_of(u, smd.select(u, "ca")).astype(np.float64), superpose=False)
    np.testing.assert_allclose(got, want, atol=1e-9)
    # TRR: the same frames at full precision, against MDAnalysis on them.
    trr = rms.RMSF(mda.Universe(GRO, TRR).select_atoms(CA)).run().results.rmsf
    got = smd.rmsf(smd.load(TRR, top=GRO), smd.select(u, "ca"), superpose=False)
    np.testing.assert_allclose(got, trr, atol=1e-6)


def test_rmsf_superposed_is_mdanalysis_align_then_rmsf():
    """Onto a reference, and onto the iterative average (the recipe of MDAnalysis's
    documentation: average, AlignTraj onto it, RMSF)."""
    mobile, ref = mda.Universe(GRO, XTC), mda.Universe(GRO)
    align.AlignTraj(mobile, ref, select=CA, in_memory=True).run()
    want = rms.RMSF(mobile.select_atoms(CA)).run().results.rmsf
    rows = table(cli("rmsf", XTC, "--top", GRO, "--reference", GRO).stdout)
    np.testing.assert_allclose([float(r["rmsf"]) for r in rows], want, atol=1e-5)
    avg = align.iterative_average(mda.Universe(GRO, XTC), select=CA, eps=1e-4)
    mobile = mda.Universe(GRO, XTC)
    align.AlignTraj(mobile, avg.results.universe, select=CA, in_memory=True).run()
    want = rms.RMSF(mobile.select_atoms(CA)).run().results.rmsf
    rows = table(cli("rmsf", XTC, "--top", GRO).stdout)
    np.testing.assert_allclose([float(r["rmsf"]) for r in rows], want, atol=1e-4)
    u = mda.Universe(GRO, XTC)
    ca = smd.select(u, "ca")
    np.testing.assert_allclose(sm.rmsf(frames_of(u), atoms=ca), want, atol=1e-4)


def test_average_structures_match_mdanalysis():
    u = mda.Universe(GRO, XTC)
    ca = smd.select(u, "ca")
    frames = frames_of(u)
    want = align.AverageStructure(mda.Universe(GRO, XTC), select=CA, ref_frame=0).run()
    avg = sm.average_structure(frames, fit_atoms=ca)
    np.testing.assert_allclose(avg.positions[ca], want.results.positions, atol=1e-4)
    assert avg.iterations == 1 and avg.fits.rotation.shape == (10, 3, 3)
    it = align.iterative_average(mda.Universe(GRO, XTC), select=CA, eps=1e-4)
    avg = sm.average_structure(frames[:, ca], iterative=True, tol=1e-4)
    np.testing.assert_allclose(avg.positions, it.results.positions, atol=1e-4)
    # Mass-weighted, every atom moved by the fits of the CA atoms.
    masses = u.atoms.masses[ca]
    it = align.iterative_average(mda.Universe(GRO, XTC), select=CA, eps=1e-5, weights="mass")
    avg = sm.average_structure(frames, fit_atoms=ca, weights=masses, iterative=True, tol=1e-5)
    np.testing.assert_allclose(avg.positions[ca], it.results.positions, atol=2e-5)
    # The converged average is the mean of the frames fitted onto it (float64: MDAnalysis
    # rounds its reference to float32 and cannot converge this far).
    f64 = frames[:, ca].astype(np.float64)
    avg = sm.average_structure(f64, iterative=True, tol=1e-9)
    again = sm.average_structure(f64, reference=avg.positions)
    np.testing.assert_allclose(again.positions, avg.positions, atol=1e-8)
    with pytest.raises(RuntimeError, match="no convergence in 1 iterations"):
        sm.average_structure(frames[:, ca], iterative=True, max_iter=1, tol=1e-9)
    # Streamed in chunks of 3 frames, the same iteration as in memory.
    streamed = smd.rmsf(smd.load(XTC, top=GRO), ca, size=3)
    np.testing.assert_allclose(streamed, sm.rmsf(frames, atoms=ca), atol=1e-5)


def test_superposed_xtc_is_aligntraj(tmp_path):
    """Read back by MDAnalysis, within one XTC quantum (0.001 nm) of AlignTraj with the
    same selection and reference frame."""
    ours, theirs = tmp_path / "ours.xtc", tmp_path / "theirs.xtc"
    cli("superpose", XTC, XTC, "--top", GRO, "--fit-select", "ca", "--ref-frame", 3, "-o", ours)
    mobile, ref = mda.Universe(GRO, XTC), mda.Universe(GRO, XTC)
    ref.trajectory[3]  # AlignTraj fits onto the reference's current frame
    align.AlignTraj(mobile, ref, select=CA, filename=str(theirs)).run()
    a, b = mda.Universe(GRO, str(ours)), mda.Universe(GRO, str(theirs))
    assert len(a.trajectory) == len(b.trajectory) == 10
    for _ in zip(a.trajectory, b.trajectory):
        assert (
            np.abs(a.atoms.positions - b.atoms.positions).max() <= 0.01 + 2e-5
        )  # float32 spacing at 60 Å
        assert a.trajectory.ts.time == b.trajectory.ts.time
    # DCD, npy: the same frames.
    cli("superpose", PDB_small, DCD, "--top", PSF, "--fit-select", "ca", "-o", tmp_path / "s.dcd")
    cli("superpose", PDB_small, DCD, "--top", PSF, "--fit-select", "ca", "-o", tmp_path / "s.npy")
    moved = np.load(tmp_path / "s.npy")
    back = frames_of(mda.Universe(PSF, str(tmp_path / "s.dcd")))
    np.testing.assert_allclose(back, moved, atol=1e-4)
    u, ref = mda.Universe(PSF, DCD), mda.Universe(PDB_small)
    ca = smd.select(u, "ca")
    want = sm.superpose(frames_of(u), ref.atoms.positions[smd.select(ref, "ca")], fit_atoms=ca)
    np.testing.assert_allclose(moved, want.coordinates, atol=1e-4)


def test_superposed_trr_keeps_time_step_box_and_turns_velocities(tmp_path):
    """TRR in, TRR out (velocities on every other frame only): positions and velocities
    moved by each frame's own fit (as sm.superpose computes it in memory), time, step and
    box as read, frames without velocities still without."""
    u = mda.Universe(GRO, TRR)
    gappy = tmp_path / "gappy.trr"
    with mda.Writer(str(gappy), len(u.atoms)) as w:
        for ts in u.trajectory:
            ts.has_velocities = ts.frame % 2 == 0
            w.write(u.atoms)
    out = tmp_path / "moved.trr"
    cli("superpose", GRO, gappy, "--top", GRO, "--fit-select", "ca", "-o", out)
    src, back = mda.Universe(GRO, str(gappy)), mda.Universe(GRO, str(out))
    ca = smd.select(src, "ca")
    ref = mda.Universe(GRO).atoms.positions[ca]
    want = sm.superpose(frames_of(src), ref, fit_atoms=ca)
    assert len(back.trajectory) == len(src.trajectory) == 10
    for k, (a, b) in enumerate(zip(src.trajectory, back.trajectory)):
        # float32 in Å, stored in nm: a few units of the last place at 90 Å.
        np.testing.assert_allclose(b.positions, want.coordinates[k], rtol=1e-6, atol=1e-5)
        assert (b.time, b.data["step"], b.has_velocities) == (a.time, a.data["step"], k % 2 == 0)
        np.testing.assert_array_equal(b.dimensions, a.dimensions)
        if k % 2 == 0:
            turned = a.velocities @ want.fit.rotation[k].T
            np.testing.assert_allclose(b.velocities, turned, rtol=1e-6, atol=1e-5)


def test_chunk_sizes_give_the_same_results(tmp_path):
    """--chunk 3 on 10 frames (chunks of 3, 3, 3 and 1) against the default single chunk."""
    for cmd in (("rmsd", GRO, XTC, "--top", GRO, "--select", "ca"), ("rmsf", XTC, "--top", GRO)):
        default = table(cli(*cmd).stdout)
        small = table(cli(*cmd, "--chunk", 3).stdout)
        assert [r.keys() for r in small] == [r.keys() for r in default]
        col = cmd[0]
        np.testing.assert_allclose(
            [float(r[col]) for r in small], [float(r[col]) for r in default], rtol=1e-8
        )
    for size in ("", 3):
        chunk = ("--chunk", size) if size else ()
        cli("superpose", GRO, XTC, "--fit-select", "ca", *chunk, "-o", tmp_path / f"s{size}.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "s3.npy"), np.load(tmp_path / "s.npy"))
    assert "--chunk" in cli("rmsf", XTC, "--top", GRO, "--chunk", 0, ok=False).stderr


def test_netcdf_trajectories(tmp_path):
    """AMBER NetCDF: RMSD against MDAnalysis's on the same file (bala.ncdf, 30 frames);
    superposed to TRR with their forces (posfor.ncdf) turned by each frame's fit."""
    rows = table(cli("rmsd", NCDF, NCDF, "--top", PRMncdf, "--select", "protein",
                     "--chunk", 7).stdout)  # fmt: skip
    want = rms.RMSD(mda.Universe(PRMncdf, NCDF), select="protein").run().results.rmsd[:, 2]
    assert len(rows) == 30
    np.testing.assert_allclose([float(r["rmsd"]) for r in rows], want, atol=1e-6)
    # Onto a turned copy of the first frame (its two frames are nearly the same), written
    # through shapematch.md, a chunk per frame.
    src = smd.load(PFncdf_Trj, top=PFncdf_Top)
    fit_atoms = smd.select(src, "protein")
    frames = frames_of(src)
    turn = sm.polar(np.random.default_rng(5).standard_normal((3, 3))).rotation
    ref = frames[0, fit_atoms] @ turn.T.astype(np.float32) + 10
    want = sm.superpose(frames, ref, fit_atoms=fit_atoms)
    out = tmp_path / "moved.trr"
    with mda.Writer(str(out), len(src.atoms)) as w:
        for chunk in smd.superposed_chunks(src, ref, fit_atoms, size=1):
            smd.write_frames(w, chunk)
    back = mda.Universe(PFncdf_Top, str(out), format="TRR")
    assert len(back.trajectory) == len(src.trajectory) == 2
    for k, (a, b) in enumerate(zip(src.trajectory, back.trajectory)):
        np.testing.assert_allclose(b.positions, want.coordinates[k], rtol=1e-6, atol=1e-5)
        assert b.has_forces and not b.has_velocities
        turned = a.forces @ want.fit.rotation[k].T
        assert np.abs(turned - a.forces).max() > 1  # a real turn
        np.testing.assert_allclose(b.forces, turned, rtol=1e-5, atol=1e-4)


def test_pdb_output_keeps_the_layout_model_by_model(tmp_path):
    out = tmp_path / "moved.pdb"
    cli("superpose", PDB_multiframe, PDB_multiframe, "--ref-frame", 2, "--select", "ca", "-o", out)
    before, after = Path(PDB_multiframe).read_text(), out.read_text()
    strip = [line[:30] + line[54:] for line in before.splitlines()]
    assert [line[:30] + line[54:] for line in after.splitlines()] == strip
    u = mda.Universe(PDB_multiframe)
    ca = smd.select(u, "ca")
    frames = frames_of(u).astype(np.float64)
    want = sm.superpose(frames, frames[2, ca], fit_atoms=ca).coordinates
    np.testing.assert_allclose(frames_of(mda.Universe(str(out))), want, atol=1.5e-3)


XYZ_2R9R, PSF_2R9R = (str(Path(PSF).parent / f"2r9r-1b.{x}") for x in ("xyz", "psf"))
NMR_GZ = str(Path(PSF).parent / "1a28.pdb.gz")


@pytest.mark.parametrize(
    ("reference", "frames", "top"),
    [
        (GRO, (XTC,), None),
        (PSF, (DCD,), None),
        (NMR_GZ, (NMR_GZ,), None),
        (PDB_small, (PDB_small, PDB_small), None),
        (PDB_small, (DCD,), PSF),
    ],
    ids=["gro-xtc", "psf-dcd", "gzipped-nmr", "two-pdb-files", "pdb-dcd"],
)
def test_pdb_output_of_any_input_is_the_superposed_frames(tmp_path, reference, frames, top):
    """MDAnalysis's multi-model PDB of every superposed frame, the same frames as .npy."""
    extra = ("--top", top) if top else ()
    sel = ("--select", "ca")
    cli("superpose", reference, *frames, *extra, *sel, "-o", tmp_path / "x.pdb")
    cli("superpose", reference, *frames, *extra, *sel, "-o", tmp_path / "x.npy")
    want = np.load(tmp_path / "x.npy")
    u = mda.Universe(str(tmp_path / "x.pdb"))
    got = frames_of(u)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=5e-4)  # PDB's %8.3f
    src = smd.load(*frames, top=top or reference)
    assert list(u.atoms.names) == list(src.atoms.names)


def test_top_gives_any_file_its_names_and_masses():
    """An XYZ whose atoms are all named H, with the PSF's masses and names through --top:
    MDAnalysis's mass-weighted RMSD on the Universe(PSF, XYZ), and its CA selection."""
    rows = table(cli("rmsd", XYZ_2R9R, XYZ_2R9R, "--top", PSF_2R9R, "--mass-weighted").stdout)
    u = mda.Universe(PSF_2R9R, XYZ_2R9R)
    want = rms.RMSD(u, u, weights="mass").run().results.rmsd[:, 2]
    np.testing.assert_allclose([float(r["rmsd"]) for r in rows], want, atol=1e-6)
    plain = table(cli("rmsd", XYZ_2R9R, XYZ_2R9R).stdout)
    assert abs(float(plain[2]["rmsd"]) - want[2]) > 1e-3  # the masses do count
    rows = table(cli("rmsd", XYZ_2R9R, XYZ_2R9R, "--top", PSF_2R9R, "--select", "name CA").stdout)
    assert {r["rmsd_atoms"] for r in rows} == {"152"}


def test_rmsf_as_given_refuses_nan(tmp_path):
    u = mda.Universe(PSF, DCD)
    path = tmp_path / "nan.dcd"
    with mda.Writer(str(path), len(u.atoms)) as w:
        for ts in u.trajectory[:6]:
            if ts.frame == 4:
                ts.positions[4] = np.nan
            w.write(u.atoms)
    err = cli("rmsf", path, "--top", PSF, "--no-superpose", "--chunk", 3, ok=False).stderr
    assert f"{path}: frame 4, atom 4: NaN or infinite coordinate" in err


def test_selections_follow_the_pdb_rule():
    """One atom per alternate-location group and the CA of modified residues, as the PDB
    reader (gemmi) has them; mmCIF through MDAnalysis (4x8u.pdbx)."""
    u = smd.load(PDB_full)

    def rows(x):  # gemmi groups a chain's atoms together; the file's order may not
        return x[np.lexsort(x.T)]

    for name in ("ca", "all"):
        want = rows(read_points(PDB_full, select=name).points)
        got = rows(u.atoms.positions[smd.select(u, name)])
        np.testing.assert_allclose(got, want, atol=1e-5)
    assert len(smd.select(u, "heavy")) == len(smd.select(u, "all"))  # no hydrogens in 4E43
    import gemmi

    # The CIF table itself: every CA row of the first model.
    loop = (
        gemmi.cif.read(PDBX)
        .sole_block()
        .find(
            "_atom_site.", ["auth_atom_id", "Cartn_x", "Cartn_y", "Cartn_z", "pdbx_PDB_model_num"]
        )
    )
    ca = [[float(r[i]) for i in (1, 2, 3)] for r in loop if r[0] == "CA" and r[4] == "1"]
    x = smd.load(PDBX)
    np.testing.assert_allclose(x.atoms.positions[smd.select(x, "ca")], ca, atol=1e-5)
    value = float(table(cli("rmsd", PDBX, PDBX, "--select", "backbone").stdout)[0]["rmsd"])
    assert value == 0.0
    adk = smd.load(GRO)
    assert len(smd.select(adk, "heavy")) == len(adk.select_atoms("not name H*"))
    assert len(smd.select(adk, "protein")) == len(adk.select_atoms("protein"))


def test_errors_are_one_line(tmp_path):
    cli("rmsd", GRO, XTC, "--select", "name ZZZ", "--top", GRO, ok=False)
    assert "no atoms in selection" in cli("rmsd", GRO, XTC, "--select", "name ZZZ",
                                          ok=False).stderr  # fmt: skip
    assert "coordinates only" in cli("rmsd", DCD, DCD, ok=False).stderr
    assert "needs bonds" in cli("rmsd", GRO, XTC, "--unwrap", ok=False).stderr
    assert "out of range" in cli("rmsd", GRO, XTC, "--ref-frame", 3, ok=False).stderr
    assert "selection 'resid x'" in cli("rmsf", GRO, "--select", "resid x", ok=False).stderr
    assert "unknown trajectory format" in cli("superpose", GRO, XTC, "-o", tmp_path / "a.txt",
                                              ok=False).stderr  # fmt: skip
    assert "atoms, the reference" in cli("rmsd", PDB_small, XTC, "--top", GRO,
                                         ok=False).stderr  # fmt: skip
    assert "atoms, the reference" in cli("superpose", GRO, DCD, "--top", PSF, "-o",
                                         tmp_path / "x.npy", ok=False).stderr  # fmt: skip


def test_streaming_memory_is_bounded_by_the_chunk(tmp_path):
    """A 400-frame DCD in chunks of 20 frames: the superposing pass holds a few chunks of
    every atom (the bound stated in shapematch.md: two, and the transform's block, here a
    third), never the trajectory (20)."""
    u = mda.Universe(PSF, DCD)
    path = tmp_path / "long.dcd"
    with warnings.catch_warnings(), mda.Writer(str(path), len(u.atoms)) as w:
        warnings.simplefilter("ignore")
        for _ in range(5):
            for _ in u.trajectory[:80]:
                w.write(u.atoms)
    long = smd.load(path, top=PSF)
    ca = smd.select(long, "ca")
    ref = frames_of(u, ca)[0]
    chunk_bytes = 20 * len(long.atoms) * 12
    trajectory_bytes = 400 * len(long.atoms) * 12
    tracemalloc.start()
    try:
        frames = 0
        with mda.Writer(str(tmp_path / "out.dcd"), len(long.atoms)) as w:
            for chunk in smd.superposed_chunks(long, ref, ca, size=20):
                smd.write_frames(w, chunk)
                frames += len(chunk.positions)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert frames == 400
    assert peak < 3.5 * chunk_bytes < trajectory_bytes / 5, (peak, chunk_bytes)


def test_python_api_contract():
    rng = np.random.default_rng(0)
    ref = rng.standard_normal((8, 3))
    turns = sm.polar(rng.standard_normal((5, 3, 3))).rotation
    frames = ref @ np.swapaxes(turns, -1, -2) + rng.standard_normal((5, 1, 3))
    mask = np.arange(8) < 5
    a = sm.superpose(frames, ref, fit_atoms=mask)
    b = sm.superpose(frames, ref[:5], fit_atoms=np.arange(5))
    c = sm.superpose(frames, ref[::-1], fit_atoms=np.arange(5), ref_atoms=np.arange(7, 2, -1))
    np.testing.assert_array_equal(a.coordinates, b.coordinates)
    np.testing.assert_array_equal(a.coordinates, c.coordinates)
    np.testing.assert_allclose(a.coordinates, np.broadcast_to(ref, frames.shape), atol=1e-12)
    inplace = frames.copy()
    moved = sm.superpose(inplace, ref, out=inplace)
    assert moved.coordinates is inplace
    np.testing.assert_array_equal(inplace, sm.superpose(frames, ref).coordinates)
    with pytest.raises(ValueError, match="overlaps frames"):
        sm.superpose(frames[:4], ref, out=frames[1:])
    with pytest.raises(ValueError, match="reference has 6 atoms"):
        sm.superpose(frames, ref[:6], fit_atoms=mask)
    with pytest.raises(ValueError, match="out of range"):
        sm.superpose(frames, ref, fit_atoms=[0, 9])
    with pytest.raises(ValueError, match="weights must have shape"):
        sm.superpose(frames, ref, fit_atoms=mask, weights=np.ones(8))
    with pytest.raises(ValueError, match="need superpose=True"):
        sm.rmsf(frames, weights=np.ones(8), superpose=False)
    np.testing.assert_allclose(sm.rmsf(frames), 0, atol=1e-12)
    # Frames of 64·k + 5 atoms (translations are added 64 points at a time), in blocks:
    # each frame moved by its own fit, as NumPy moves it.
    for n in (5, 64, 1221):  # the last in two blocks
        many = rng.standard_normal((300, n, 3)).astype(np.float32)
        moved = sm.superpose(many, many[0], fit_atoms=np.arange(4))
        fit = moved.fit
        want = np.einsum("fij,fnj->fni", fit.rotation, many) + fit.translation[:, None, :]
        np.testing.assert_allclose(moved.coordinates, want, atol=1e-5)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kind", ["plain", "weights", "scale"])
def test_superpose_all_atoms_is_align_then_apply(d, kind):
    """Float32 frames fitted on every atom (the core fits and moves each group of frames
    while in cache, or fits all first where they move in place): the fits are
    ``sm.align``'s, bit for bit, and every point is moved by its frame's fit as float64
    NumPy moves it, to the one rounding of the result; a NaN frame in place is an error
    that leaves the frames as they were."""
    rng = np.random.default_rng(d)
    ref = (rng.standard_normal((57, d)) * 4 + 300).astype(np.float32)
    frames = (ref + rng.standard_normal((1001, 57, d))).astype(np.float32)
    kw = {"plain": {}, "weights": {"weights": rng.random(57)}, "scale": {"scale": True}}[kind]
    fit = sm.align(frames, ref, **kw)
    lin = (fit.rotation * fit.scale[:, None, None]).astype(np.float64)
    want = np.einsum("fij,fnj->fni", lin, frames.astype(np.float64)) + fit.translation[:, None]
    inplace = frames.copy()
    for got in (sm.superpose(frames, ref, **kw), sm.superpose(inplace, ref, out=inplace, **kw)):
        for name in ("rotation", "translation", "scale", "rmsd", "rank"):
            np.testing.assert_array_equal(getattr(got.fit, name), getattr(fit, name), name)
        assert got.coordinates.dtype == np.float32
        bound = np.finfo(np.float32).eps * np.abs(want).max()
        assert np.abs(got.coordinates - want).max() <= bound
    bad = frames.copy()
    bad[-1, 3, 0] = np.nan
    before = bad.copy()
    with pytest.raises(ValueError, match=r"1000, 3"):
        sm.superpose(bad, ref, out=bad, **kw)
    np.testing.assert_array_equal(bad, before)


def test_frame_positions_and_masses_match_mdanalysis():
    # md's own reads, against MDAnalysis's universe of the same files.
    u, peer = smd.load(PSF, DCD), mda.Universe(PSF, DCD)
    np.testing.assert_array_equal(
        smd.frame_positions(u, 3), peer.trajectory[3].positions.astype(np.float64)
    )
    with pytest.raises(IndexError, match="frame 98 out of range: the file has 98 frames"):
        smd.frame_positions(u, len(peer.trajectory))
    atoms = np.array([0, 5, 9])
    np.testing.assert_array_equal(smd.masses(u, atoms), peer.atoms.masses[atoms])
    u.atoms[5].mass = 0.0  # a massless atom: no mass weighting
    assert smd.masses(u, atoms) is None
