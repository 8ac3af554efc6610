"""Writers change coordinates and nothing else: for every format, a diff of input and
output touches only coordinate fields, and the fields hold the transformed values to the
digits that round-trip the dtype. Real files where a package ships them (MDAnalysisTests'
PDB and XYZ), hand-made fixtures generated here otherwise."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reference import rotation

CLI = [sys.executable, "-m", "shapematch"]
SEP = re.compile(r"([\s,;]+)")


def run(*args, ok=True):
    p = subprocess.run([*CLI, *map(str, args)], capture_output=True)
    if ok:
        assert p.returncode == 0, p.stderr.decode()
    return p


def mdatests(name: str) -> Path:
    spec = importlib.util.find_spec("MDAnalysisTests")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("MDAnalysisTests is not installed")
    # The data folder only: importing the package would import MDAnalysis.
    return Path(spec.submodule_search_locations[0]) / "data" / name


def target_for(points: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A rotated, moved copy of ``points`` as a .npy target; returns it and the fit."""
    rng = np.random.default_rng(7)
    d = points.shape[1]
    tgt = points @ rotation(d, rng).T + rng.uniform(-5, 5, d)
    np.save(path, tgt)
    return tgt


def align_to_copy(tmp_path: Path, src: Path, *extra) -> tuple[Path, dict, bytes]:
    from shapematch.io import read_points

    pts = read_points(src).points
    tgt = tmp_path / "target.npy"
    target_for(pts, tgt)
    out = tmp_path / f"out{src.suffix}"
    p = run("align", src, tgt, "-o", out, "--json", *extra)
    return out, json.loads(p.stdout), p.stderr


def expected(report: dict, points: np.ndarray) -> np.ndarray:
    r, t, s = np.array(report["rotation"]), np.array(report["translation"]), report["scale"]
    return s * points @ r.T + t


def token_diff(before: bytes, after: bytes, coordinate) -> list[tuple[int, int, str, str]]:
    """Every (line, token, old, new) that differs; asserts that separators, line count
    and token count are identical and that only tokens ``coordinate(line, k)`` changed."""
    a, b = before.decode().split("\n"), after.decode().split("\n")
    assert len(a) == len(b)
    changed = []
    for i, (x, y) in enumerate(zip(a, b)):
        tx, ty = SEP.split(x), SEP.split(y)
        assert len(tx) == len(ty), (i, x, y)
        for k, (u, v) in enumerate(zip(tx, ty)):
            if u != v:
                assert k % 2 == 0, f"line {i + 1}: separator changed: {x!r} -> {y!r}"
                assert coordinate(i, k // 2, tx), f"line {i + 1}: not a coordinate: {u} -> {v}"
                changed.append((i, k // 2, u, v))
    return changed


def check_values(changed, report, before_values: np.ndarray, digits: int | None = None):
    new = np.array([float(v) for *_, v in changed]).reshape(-1, before_values.shape[1])
    np.testing.assert_array_equal(new, expected(report, before_values))
    if digits:  # written with the round-trip digits of the dtype
        sig = [
            len(re.split("[eE]", v)[0].lstrip("-").replace(".", "").lstrip("0"))
            for *_, v in changed
        ]
        assert max(sig) == digits


def test_pdb_real_files_keep_every_byte_but_columns_31_to_54(tmp_path):
    for name in ("adk_closed.pdb", "4E43.pdb", "nmr_neopetrosiamide.pdb"):
        src = tmp_path / name
        shutil.copy(mdatests(name), src)
        out, report, _ = align_to_copy(tmp_path, src)
        a, b = src.read_bytes().split(b"\n"), out.read_bytes().split(b"\n")
        assert len(a) == len(b)
        xyz_a, xyz_b = [], []
        for x, y in zip(a, b):
            if x[:6] in (b"ATOM  ", b"HETATM"):
                assert x[:30] + x[54:] == y[:30] + y[54:]
                xyz_a.append([float(x[c : c + 8]) for c in (30, 38, 46)])
                xyz_b.append([float(y[c : c + 8]) for c in (30, 38, 46)])
            else:  # CRYST1, CONECT, REMARK, MODEL ... byte for byte, none added
                assert x == y
        np.testing.assert_allclose(xyz_b, expected(report, np.array(xyz_a)), atol=5e-4)


def test_pdb_alpha_carbons_and_alternate_locations():
    from shapematch.io import read_points

    # 4E43: 204 residues, some atoms with alternate locations: one CA per residue.
    assert len(read_points(mdatests("4E43.pdb"), select="ca").points) == 204
    # The modified residue SME (HETATM) of the NMR structure has its CA counted.
    assert len(read_points(mdatests("nmr_neopetrosiamide.pdb"), select="ca").points) == 28
    # CHARMM-style left-aligned names: CA is still the alpha carbon.
    assert len(read_points(mdatests("adk_closed.pdb"), select="ca").points) == 214


def test_pdb_selection_rules(tmp_path):
    """Alt locs: highest occupancy, first on a tie; a calcium ion is not an alpha carbon."""
    rec = "{:6s}{:5d} {:4s}{:1s}{:3s} A{:4d}    {:8.3f}{:8.3f}{:8.3f}{:6.2f}  0.00          {:>2s}"
    lines = [
        rec.format("ATOM", 1, " N  ", "", "ALA", 1, 0, 0, 0, 1, "N"),
        rec.format("ATOM", 2, " CA ", "A", "ALA", 1, 1, 0, 0, 0.4, "C"),
        rec.format("ATOM", 3, " CA ", "B", "ALA", 1, 2, 0, 0, 0.6, "C"),
        rec.format("ATOM", 4, " C  ", "A", "ALA", 1, 3, 0, 0, 0.5, "C"),
        rec.format("ATOM", 5, " C  ", "B", "ALA", 1, 4, 0, 0, 0.5, "C"),
        rec.format("HETATM", 6, "CA  ", "", " CA", 2, 9, 9, 9, 1, "CA"),
    ]
    path = tmp_path / "alt.pdb"
    path.write_text("\n".join([*lines, "END", ""]))
    from shapematch.io import read_points

    pf = read_points(path)
    np.testing.assert_array_equal(pf.points[:, 0], [0, 2, 3, 9])
    np.testing.assert_array_equal(read_points(path, select="ca").points, [[2, 0, 0]])


def test_pdb_value_that_does_not_fit_names_the_atom(tmp_path):
    src = tmp_path / "a.pdb"
    src.write_text(
        "ATOM      1  CA  ALA A   1       0.000   0.000   0.000  1.00  0.00           C\n"
        "ATOM      2  CA  ALA A   2       1.000   0.000   0.000  1.00  0.00           C\n"
        "ATOM      3  CA  ALA A   3       0.000   1.000   0.000  1.00  0.00           C\n"
    )
    far = tmp_path / "far.npy"
    np.save(far, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]) + 1e6)
    p = run("align", src, far, "-o", tmp_path / "out.pdb", ok=False)
    assert p.returncode == 2 and p.stderr.decode().count("\n") == 1
    assert "a.pdb:1: atom CA ALA A1" in p.stderr.decode()
    assert not (tmp_path / "out.pdb").exists()


def test_xyz_real_files(tmp_path):
    for name in ("2r9r-1b.xyz", "mini.xyz"):
        src = tmp_path / name
        shutil.copy(mdatests(name), src)
        out, report, _ = align_to_copy(tmp_path, src)
        changed = token_diff(src.read_bytes(), out.read_bytes(), lambda i, k, t: k in (1, 2, 3))
        from shapematch.io import read_points

        check_values(changed, report, read_points(src, all_frames=True).points.reshape(-1, 3))


def test_extended_xyz_keeps_its_columns(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.standard_normal((6, 3))
    lines = ["6", 'Properties=species:S:1:pos:R:3:forces:R:3 energy=-1.5 pbc="F F F"']
    lines += [
        f"C  {x:.8f}  {y:.8f}  {z:.8f}  {f:.4f} {g:.4f} {h:.4f}"
        for (x, y, z), (f, g, h) in zip(pts, rng.standard_normal((6, 3)))
    ]
    src = tmp_path / "ext.xyz"
    src.write_text("\n".join(lines) + "\n")
    out, report, _ = align_to_copy(tmp_path, src)
    changed = token_diff(src.read_bytes(), out.read_bytes(), lambda i, k, t: k in (1, 2, 3))
    check_values(changed, report, np.loadtxt(src, skiprows=2, usecols=(1, 2, 3)), digits=17)


def test_obj_keeps_colours_faces_and_comments(tmp_path):
    rng = np.random.default_rng(4)
    pts = rng.standard_normal((5, 3))
    body = [
        f"v {x:.6f} {y:.6f} {z:.6f} {c:.3f} 0.5 1  # vertex {i}"
        for i, ((x, y, z), c) in enumerate(zip(pts, rng.uniform(0, 1, 5)))
    ]
    src = tmp_path / "mesh.obj"
    src.write_bytes(
        ("# made here\r\no thing\r\n" + "\r\n".join(body) + "\r\nvn 0 0 1\r\nf 1 2 3\r\n").encode()
    )
    out, report, _ = align_to_copy(tmp_path, src)
    changed = token_diff(
        src.read_bytes(), out.read_bytes(), lambda i, k, t: t[0] == "v" and k in (1, 2, 3)
    )
    check_values(changed, report, pts.round(6), digits=17)
    assert out.read_bytes().count(b"\r\n") == src.read_bytes().count(b"\r\n")


def test_text_keeps_comments_header_and_bom(tmp_path):
    rng = np.random.default_rng(5)
    pts = rng.standard_normal((8, 3))
    rows = [f"{x:.25f},{y:.4f},{z:.4f}  # row {i}" for i, (x, y, z) in enumerate(pts)]
    src = tmp_path / "excel.csv"
    # A UTF-8 byte-order mark (Excel) is not a header: every row is a point.
    src.write_bytes(b"\xef\xbb\xbf" + "\n".join(rows).encode() + b"\n")
    out, report, _ = align_to_copy(tmp_path, src)
    assert report["fit_atoms"] == 8
    raw = out.read_bytes()
    assert raw.startswith(b"\xef\xbb\xbf")
    changed = token_diff(src.read_bytes()[3:], raw[3:], lambda i, k, t: k < 3)
    before = np.array([[float(v) for v in r.split("#")[0].split(",")] for r in rows])
    check_values(changed, report, before)
    # The first column had about 25 significant digits: more than 17, so it keeps more.
    first = [v.replace(".", "").lstrip("-").lstrip("0") for i, k, u, v in changed if k == 0]
    assert min(map(len, first)) > 17


def test_npy_float_keeps_header_and_int_becomes_float64(tmp_path):
    rng = np.random.default_rng(6)
    pts = rng.standard_normal((2, 7, 3)).astype(np.float32)
    src = tmp_path / "traj.npy"
    np.save(src, np.asfortranarray(pts))
    out, report, err = align_to_copy(tmp_path, src, "--source-frame", "1")
    header = src.read_bytes()[:128]
    assert out.read_bytes()[:128] == header and b"note" not in err
    a = np.load(out)
    assert a.dtype == np.float32 and a.flags.f_contiguous
    np.testing.assert_array_equal(
        a,
        expected(report, pts.reshape(-1, 3).astype(np.float64))
        .reshape(pts.shape)
        .astype(np.float32),
    )
    small = tmp_path / "u8.npy"
    np.save(small, np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], dtype=np.uint8))
    moved = tmp_path / "moved.npy"
    np.save(moved, np.array([[-10, 0, 0], [0, 0, 0], [-10, 10, 0], [-10, 0, 10]], dtype=float))
    p = run("align", small, moved, "-o", tmp_path / "o.npy")
    assert "uint8" in p.stderr.decode() and "float64" in p.stderr.decode()
    o = np.load(tmp_path / "o.npy")
    assert o.dtype == np.float64 and o.min() == pytest.approx(-10)  # not 246


def _ply(tmp_path, name, text, xyz_type):
    plyfile = pytest.importorskip("plyfile")
    v = np.array(
        [
            (1, 2, 3, 255, 0, 0, 0.25),
            (4, 1, 0, 0, 255, 0, 0.5),
            (0, 5, 2, 0, 0, 255, 0.75),
            (3, 3, 3, 10, 20, 30, 1.0),
        ],
        dtype=[
            ("x", xyz_type),
            ("y", xyz_type),
            ("z", xyz_type),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("quality", "f4"),
        ],
    )
    f = np.array([([0, 1, 2],), ([1, 2, 3],)], dtype=[("vertex_indices", "i4", (3,))])
    path = tmp_path / name
    plyfile.PlyData(
        [plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")],
        text=text,
        comments=["made by the test"],
    ).write(str(path))
    return path


@pytest.mark.parametrize("text", [True, False])
def test_ply_float_changes_only_coordinates(tmp_path, text):
    plyfile = pytest.importorskip("plyfile")
    src = _ply(tmp_path, "m.ply", text, "f4")
    out, report, err = align_to_copy(tmp_path, src)
    a, b = src.read_bytes(), out.read_bytes()
    head = a[: a.index(b"end_header") + 11]
    assert b[: len(head)] == head and b"note" not in err
    before, after = plyfile.PlyData.read(str(src)), plyfile.PlyData.read(str(out))
    for name in ("red", "green", "blue", "quality"):
        np.testing.assert_array_equal(before["vertex"][name], after["vertex"][name])
    faces = [np.stack(p["face"]["vertex_indices"]) for p in (before, after)]
    np.testing.assert_array_equal(*faces)
    pts = np.column_stack([before["vertex"][c] for c in "xyz"]).astype(np.float64)
    got = np.column_stack([after["vertex"][c] for c in "xyz"])
    np.testing.assert_array_equal(got, expected(report, pts).astype(np.float32))
    if text:  # float32 properties: 9 significant digits, other tokens untouched
        changed = token_diff(a[len(head) :], b[len(head) :], lambda i, k, t: i < 4 and k < 3)
        assert (
            max(len(v.replace(".", "").lstrip("-").lstrip("0").split("e")[0]) for *_, v in changed)
            == 9
        )
    else:
        assert len(a) == len(b)


@pytest.mark.parametrize("text", [True, False])
def test_ply_integer_coordinates_become_double(tmp_path, text):
    plyfile = pytest.importorskip("plyfile")
    src = _ply(tmp_path, "i.ply", text, "i4")
    tgt = tmp_path / "t.npy"
    pts = np.column_stack([plyfile.PlyData.read(str(src))["vertex"][c] for c in "xyz"]).astype(
        float
    )
    np.save(tgt, pts - 20)  # moved below zero: an unsigned or narrow type would wrap
    out = tmp_path / "o.ply"
    p = run("align", src, tgt, "-o", out)
    assert "integer coordinates" in p.stderr.decode() and "double" in p.stderr.decode()
    after = plyfile.PlyData.read(str(out))
    assert {p.name: p.val_dtype for p in after["vertex"].properties}["x"] in (
        "f8",
        "<f8",
        ">f8",
        "double",
    )
    got = np.column_stack([after["vertex"][c] for c in "xyz"])
    np.testing.assert_allclose(got, pts - 20, atol=1e-9)
    np.testing.assert_array_equal(after["vertex"]["red"], [255, 0, 0, 10])

    # The header changes in the coordinates' property types only, also when binary.
    def header(raw):
        return raw[: raw.index(b"end_header")].decode().split("\n")

    for x, y in zip(header(src.read_bytes()), header(out.read_bytes()), strict=True):
        assert x == y or (x.rsplit(" ", 1)[0] == "property int" and y == f"property double {x[-1]}")


def test_pdb_anisou_is_rotated_with_the_atoms(tmp_path):
    """A quarter turn about z: U11 and U22 swap, U13 and U23 swap (one changing sign) and
    U12 changes sign; the atom line moves; the rest of each line stays."""
    src = tmp_path / "u.pdb"
    atoms = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 3.0)]
    lines = []
    for k, (x, y, z) in enumerate(atoms):
        head = f"{k + 1:5d}  CA  ALA A{k + 1:4d}"
        lines.append(f"ATOM  {head}    {x:8.3f}{y:8.3f}{z:8.3f}  1.00  0.00           C")
        lines.append(f"ANISOU{head}  {100:7d}{200:7d}{300:7d}{10:7d}{20:7d}{30:7d}       C")
    src.write_text("\n".join(lines) + "\n")
    tgt = tmp_path / "t.npy"
    np.save(tgt, np.array([[-y, x, z] for x, y, z in atoms]))  # x -> y, y -> -x
    out = tmp_path / "o.pdb"
    run("align", src, tgt, "-o", out)
    for a, b in zip(src.read_text().splitlines(), out.read_text().splitlines()):
        if a.startswith("ANISOU"):
            assert a[:28] + a[70:] == b[:28] + b[70:]
            assert [int(b[c : c + 7]) for c in range(28, 70, 7)] == [200, 100, 300, -10, -30, 20]


@pytest.mark.parametrize("name", ["4x8u.pdbx", "mmcif/1YJP.cif"])
def test_mmcif_real_files_keep_every_byte_but_the_cartn_values(tmp_path, name):
    """Token by token, separators included, only ``_atom_site.Cartn_x/y/z`` values change
    (the rows of these files are one line each); as gemmi reads them, they hold the
    transformed values to the file's own three decimals."""
    import gemmi

    src = tmp_path / Path(name).name
    shutil.copy(mdatests(name), src)
    out, report, _ = align_to_copy(tmp_path, src)
    block = gemmi.cif.read(str(src))[0]
    tags = list(block.find_loop("_atom_site.Cartn_x").get_loop().tags)
    cols = {tags.index(f"_atom_site.Cartn_{a}") for a in "xyz"}
    changed = token_diff(
        src.read_bytes(),
        out.read_bytes(),
        lambda i, k, tx: tx[0] in ("ATOM", "HETATM") and k in cols,
    )
    assert len(changed) > 0.9 * 3 * len(block.find_loop("_atom_site.Cartn_x"))

    def xyz(path: Path) -> np.ndarray:
        b = gemmi.cif.read(str(path))[0]
        return np.array([[float(v) for v in b.find_loop(f"_atom_site.Cartn_{a}")] for a in "xyz"]).T

    np.testing.assert_allclose(xyz(out), expected(report, xyz(src)), atol=5e-4 + 1e-12)


#: Coordinate tokens: what numpy.loadtxt reads is read, to the same value; the rest, Python's
#: extras among them (underscores, non-ASCII digits, hexadecimal), is an error.
TOKENS = [
    "1", "+1", "-1", "1.", ".5", "+.5", "-.5e-3", "1e5", "1E+05", "00012", "-0", "1e0500",
    "1e-500", "inf", "+inf", "-Inf", "INFINITY", "nan", "-nan", "+NaN",
    "1_0", "1_000.5", "1e1_0", "\u0661", "\uff11", "0x10", "0x1p3", "0b1", "1j", "1d5", "1e",
    "e5", ".", "+", "--1", "+-1", "1e+-5", "1.5.2", "infinit", "nan(1)", "in_f",
]  # fmt: skip


def _loadtxt(token):
    import io

    try:
        return float(np.loadtxt(io.StringIO(token)))
    except ValueError:
        return None


@pytest.mark.parametrize("token", TOKENS)
@pytest.mark.parametrize("fmt", ["txt", "xyz", "obj"])
def test_text_numbers_are_what_loadtxt_reads(tmp_path, token, fmt):
    from shapematch.io import PointFileError, read_points

    want = _loadtxt(token)
    body = {
        "txt": f"0 0 0\n{token} 1 1\n",  # after a line of numbers: no header
        "xyz": f"2\n\nC 0 0 0\nC {token} 1 1\n",
        "obj": f"v 0 0 0\nv {token} 1 1\n",
    }[fmt]
    path = tmp_path / f"t.{fmt}"
    path.write_text(body, encoding="utf-8")
    line = ":4:" if fmt == "xyz" else ":2:"
    if want is None:
        with pytest.raises(PointFileError, match=line):
            read_points(path)
    elif not np.isfinite(want):  # a number, which the reader refuses as a coordinate
        with pytest.raises(PointFileError, match=line + " coordinate is NaN or infinite"):
            read_points(path)
    else:
        got = read_points(path).points[1, 0]
        assert got == want and np.signbit(got) == np.signbit(want)


def test_text_first_line_with_python_only_numbers_is_no_header(tmp_path):
    from shapematch.io import PointFileError, read_points

    path = tmp_path / "t.txt"
    path.write_text("1_0 1 1\n2 2 2\n3 3 4\n")
    with pytest.raises(PointFileError, match=r"t.txt:1: .*'1_0' is not a number"):
        read_points(path)
    path.write_text("x y z\n2 2 2\n3 3 4\n")  # a header: skipped
    assert read_points(path).points.shape == (2, 3)


def test_gro_real_file_keeps_every_byte_but_the_coordinate_columns(tmp_path):
    """GRO's three coordinate fields (nm, the file's own width) change, nothing else: not
    the title, names, velocities or box."""
    src = tmp_path / "adk.gro"
    shutil.copy(mdatests("adk_oplsaa.gro"), src)
    out, report, _ = align_to_copy(tmp_path, src)
    a, b = src.read_bytes().split(b"\n"), out.read_bytes().split(b"\n")
    assert len(a) == len(b) and a[:2] == b[:2] and a[-2:] == b[-2:]
    atoms = a[2:-2]
    for x, y in zip(atoms, b[2:-2]):
        assert x[:20] + x[44:] == y[:20] + y[44:]
    xyz = [[float(line[c : c + 8]) for c in (20, 28, 36)] for line in atoms]
    moved = [[float(line[c : c + 8]) for c in (20, 28, 36)] for line in b[2:-2]]
    want = expected(report, np.array(xyz) * 10) / 10
    np.testing.assert_allclose(moved, want, atol=5e-4 + 1e-12)
