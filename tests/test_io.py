"""shapematch.io directly, format by format, on real files (MDAnalysisTests' structures,
PyVista's meshes) and small made ones: what each reads, that writing back with the identity
gives the file's own bytes, that a moved file reads back as the moved points with every byte
outside the coordinates as it was, atoms written in another order, and the refusals. The
command-line tests go through the same readers; these need no subprocess."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import MDAnalysisTests.datafiles as mdt
import numpy as np
import pytest

import shapematch.io as smio
from shapematch.io._base import Context, Reorderable

PYVISTA = Path(importlib.util.find_spec("pyvista").submodule_search_locations[0]) / "examples"
MDT = Path(mdt.PDB_small).parent

ANGLE = 0.7
R = np.array([[np.cos(ANGLE), -np.sin(ANGLE), 0], [np.sin(ANGLE), np.cos(ANGLE), 0], [0, 0, 1]])
T = np.array([1.5, -2.0, 0.25])


def move(x: np.ndarray) -> np.ndarray:
    d = x.shape[-1]
    return x @ R[:d, :d].T + T[:d]


def _made(tmp: Path) -> dict[str, Path]:
    """Small files of the formats that need no real one, with the layouts readers trip on:
    a header line, CRLF endings, a BOM, comments, frames, extended XYZ, faces, orders."""
    files = {
        "lines.csv": "x,y,z\n0.5,1,2\n-3.25,4e-1,5\n6,7,8.125\n",
        "crlf.txt": "\ufeff# two columns\r\n1 2\r\n3 4.5\r\n-6 7\r\n",
        "frames.xyz": "3\nfirst\nC 0 0 0\nO 1.2 0 0\nH 0 1 0\n"
        "3\nsecond\nC 0.1 0 0\nO 1.3 0 0\nH 0 1.1 0\n",
        "extended.xyz": "2\nProperties=species:S:1:pos:R:3:forces:R:3 energy=1\nCl 1 2 3 9 9 9\n"
        "8 4 5 6 9 9 9\n",
        "mesh.obj": "# cube corner\nv 0 0 0\nv 1 0 0 1.0\nv 0 1 0\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\n",
    }
    out = {}
    for name, text in files.items():
        out[name] = tmp / name
        out[name].write_bytes(text.encode("utf-8"))
    rng = np.random.default_rng(3)
    for name, a in {
        "f64.npy": rng.normal(size=(5, 3)),
        "f32_frames.npy": rng.normal(size=(2, 4, 3)).astype(np.float32),
        "fortran.npy": np.asfortranarray(rng.normal(size=(6, 2))),
    }.items():
        out[name] = tmp / name
        np.save(out[name], a)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    made = _made(tmp_path_factory.mktemp("io"))
    real = {
        "adk_open.pdb": Path(mdt.PDB_small),
        "multiframe.pdb": Path(mdt.PDB_multiframe),
        "mini.xyz": MDT / "mini.xyz",
        "adk.gro": Path(mdt.GRO),
        "1YJP.cif": MDT / "mmcif" / "1YJP.cif",
        "ant.ply": PYVISTA / "ant.ply",
        "sphere.ply": PYVISTA / "sphere.ply",
        "1BD2_short.cif.gz": MDT / "mmcif" / "1BD2_short.cif.gz",
    }
    return made | real


# Formats whose identity write-back is the file's own bytes (MDAnalysis's writer, used for
# gzipped and other structures, rewrites the file).
BYTE_FOR_BYTE = {"text", "npy", "xyz", "pdb", "ply", "obj", "mmcif"}
REORDERABLE = {"text", "npy", "xyz", "pdb"}
# How close a moved file reads back to the moved points: the format's printed precision.
PRECISION = {"pdb": 5e-4, "molecular": 5e-3, "mmcif": 5e-4, "ply": 1e-4}


def _fmt(path: Path) -> str:
    return (
        "molecular"
        if path.name.endswith(".gro") or path.name.endswith(".gz")
        else (smio.detect_format(path))
    )


def test_every_format_has_files(files):
    assert {_fmt(p) for p in files.values()} == set(smio.FORMATS)


NAMES = [
    "lines.csv", "crlf.txt", "frames.xyz", "extended.xyz", "mesh.obj", "f64.npy",
    "f32_frames.npy", "fortran.npy", "adk_open.pdb", "multiframe.pdb", "mini.xyz", "adk.gro",
    "1YJP.cif", "ant.ply", "sphere.ply", "1BD2_short.cif.gz",
]  # fmt: skip


def test_the_names_cover_the_files(files):
    assert sorted(NAMES) == sorted(files)


@pytest.mark.parametrize("name", NAMES)
def test_a_file_reads_and_writes_back(files, name, tmp_path):
    path = files[name]
    pf = smio.read_points(path, all_frames=True)
    assert pf.fmt == smio.detect_format(path)
    assert pf.points.ndim == 3 and pf.points.shape[-1] in (2, 3) and pf.points.dtype == np.float64
    assert np.isfinite(pf.points).all() and len(pf.points) == pf.frames
    assert isinstance(pf.context, Context)
    assert isinstance(pf.context, Reorderable) or pf.fmt not in REORDERABLE
    first = smio.read_points(path)
    np.testing.assert_array_equal(first.points, pf.points[0])

    if path.name.endswith(".cif.gz"):
        with pytest.raises(smio.PointFileError, match=r"MDAnalysis cannot write \.cif files"):
            pf.render(move)
        return
    same, note = pf.render(lambda x: x)
    if pf.fmt in BYTE_FOR_BYTE and _fmt(path) != "molecular":
        assert same == path.read_bytes() and note is None

    moved, note = pf.render(move)
    out = tmp_path / path.name.removesuffix(".gz")
    out.write_bytes(moved)
    back = smio.read_points(out, all_frames=True)
    tol = PRECISION.get(_fmt(path), 1e-12)
    if pf.fmt == "npy" and "f32" in name:
        tol = 1e-5
    np.testing.assert_allclose(back.points, move(pf.points), rtol=0, atol=tol)
    if pf.fmt in ("text", "xyz", "obj", "pdb", "molecular", "mmcif"):
        _only_coordinates_changed(path, pf, moved)


def _only_coordinates_changed(path: Path, pf: smio.PointFile, moved: bytes) -> None:
    """Every line without a coordinate is as it was; so are a PDB record's columns outside
    31-54 and a GRO atom line's outside its coordinate fields."""
    if path.name.endswith(".gz"):
        return
    old, new = path.read_bytes().split(b"\n"), moved.split(b"\n")
    assert len(old) == len(new)
    ctx = pf.context
    if pf.fmt in ("text", "xyz", "obj"):
        touched = {line for line, _, _ in ctx.spans}
        assert [o for i, o in enumerate(old) if i not in touched] == [
            n for i, n in enumerate(new) if i not in touched
        ]
    elif pf.fmt == "pdb":
        for o, n in zip(old, new):
            if o[:6] in (b"ATOM  ", b"HETATM"):
                assert o[:30] + o[54:] == n[:30] + n[54:]
            elif o[:6] != b"ANISOU":
                assert o == n
    elif path.suffix == ".gro":
        w = ctx.fields.width
        rows = set(ctx.fields.rows)
        for i, (o, n) in enumerate(zip(old, new)):
            assert (o[:20] + o[20 + 3 * w :] == n[:20] + n[20 + 3 * w :]) if i in rows else o == n


@pytest.mark.parametrize("name", ["lines.csv", "frames.xyz", "f32_frames.npy", "multiframe.pdb"])
def test_atoms_written_in_another_order(files, name, tmp_path):
    path = files[name]
    pf = smio.read_points(path, all_frames=True)
    rng = np.random.default_rng(5)
    order = rng.permutation(pf.points.shape[1])
    if pf.fmt == "pdb":
        # gemmi reads a residue's atoms together, so a PDB file is reordered within its
        # residues (columns 22-27) to read back in record order.
        lines = path.read_text().split("\n")
        residue = [line[21:27] for line in lines if line[:6] in ("ATOM  ", "HETATM")]
        residue = np.array(residue[: pf.points.shape[1]])
        order = np.concatenate([rng.permutation(np.flatnonzero(residue == r)) for r in
                                dict.fromkeys(residue)])  # fmt: skip
    data, _ = pf.render(lambda x: x, order)
    out = tmp_path / path.name
    out.write_bytes(data)
    back = smio.read_points(out, all_frames=True)
    np.testing.assert_array_equal(back.points, pf.points[:, order])


def test_meshes_and_elements(files):
    ant = smio.read_points(files["ant.ply"])
    assert ant.points.shape == (486, 3) and len(ant.edges(np.arange(486)))
    mesh = smio.read_points(files["mesh.obj"])
    np.testing.assert_array_equal(mesh.edges(np.arange(3)), [[0, 1], [0, 2], [1, 2]])
    assert list(smio.read_points(files["extended.xyz"]).elements) == ["Cl", "O"]
    np.testing.assert_array_equal(
        smio.read_points(files["extended.xyz"]).points, [[1, 2, 3], [4, 5, 6]]
    )
    pdb = smio.read_points(files["adk_open.pdb"], select="ca")
    assert len(pdb.points) == 214  # adenylate kinase's residues


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.txt", "1 2 3\n4 5\n", "a.txt:2: expected 3 coordinates like the first line, got 2"),
        ("b.txt", "1 2 3\n1_0 1 1\n", "b.txt:2: cannot parse '1_0 1 1' as numbers"),
        ("c.txt", "1 2 3\n4 nan 6\n", "c.txt:2: coordinate is NaN or infinite"),
        ("d.xyz", "3\n\nC 0 0 0\n", "d.xyz:1: frame announces 3 atoms, file ends early"),
        ("e.obj", "v 1 2\n", "e.obj:1: expected 'v x y z', got 'v 1 2'"),
        ("f.txt", "", "f.txt: no points"),
        ("g.stl", "solid", "g.stl: unknown format '.stl'"),
        ("h.zarr", "", "h.zarr: a Zarr store, which shapematch.dask.from_zarr reads"),
    ],
)
def test_refusals_name_the_file_and_line(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(smio.PointFileError) as e:
        smio.read_points(path)
    assert str(e.value).startswith(f"{path.parent}/{message}" if "/" not in message else message)


def test_a_frame_out_of_range_and_a_missing_file(files, tmp_path):
    with pytest.raises(smio.PointFileError, match="frame 2 out of range: the file has 2 frames"):
        smio.read_points(files["frames.xyz"], frame=2)
    with pytest.raises(smio.PointFileError, match="no such file"):
        smio.read_points(tmp_path / "absent.pdb")
