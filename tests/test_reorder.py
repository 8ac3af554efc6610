"""Atom reordering (`sm.reorder`, `shapematch align --reorder`) against the true matching.

Every molecule is copied with its atoms shuffled within their elements, turned by a random
rotation, moved, and given 0.01 Å of Gaussian noise; the RMSD of the known true matching,
from an independent float64 NumPy Kabsch (``reference.umeyama``), is the noise level that
must be recovered. Molecules come from the `rmsd` package's sdist (tests/resources, fetched
by scripts/fetch_rmsd_resources.py), from MDAnalysisTests (C60, a mixture of four small
molecules, two MOL2 ligands) and are built here from bond lengths and angles: methane,
benzene, SF6, adamantane, n-hexane.

Side by side with `rmsd` 1.7's default method (`reorder_inertia_hungarian`), on 20 copies
each of the built molecules (the seeds below, noise on the copy only, so that symmetric
matchings of the ideal geometry tie exactly with the true one):

    molecule     atoms  rmsd 1.7 fails  worst RMSD (Å)   sm.reorder fails
    methane          5         10 / 20            1.12                  0
    SF6              7          9 / 20            1.67                  0
    adamantane      26         19 / 20            2.65                  0
    n-hexane        20         14 / 20            1.38                  0
    benzene         12          0 / 20            0.017                 0

Its failures: the spherical tops (methane, SF6, adamantane) have no unique inertia frame,
and n-hexane's best candidate is a mirror image (it tries the improper axis flips and judges
them after mirroring, so it returns the matching of a reflection, 1.38 Å once turned
properly). On the rmsd package's own 36 XYZ molecules (5 copies each), ours recovers the
noise level on all; it fails on 2-4 of 5 copies of each of the four ethane files (worst
1.28 Å), both butanes (1.32 Å) and the six C6H7 files (0.98 Å), and on none of the
others. With noise on both copies (the frames then split by noise) ours still recovers
the noise level everywhere (`test_noise_on_both_copies`). `test_peer_failures` checks the
table (measured with NumPy 2.4.6 and OpenBLAS on the project's machine).

Small near-symmetric tops (``SMALL_TOPS``: the chemical component dictionary's SO4 and PO4,
tetrahedra, an octahedron, square-planar, trigonal-bipyramidal, a cube) are held to the
brute-force optimum (every permutation within elements, a batched NumPy Kabsch), by the
enumeration and by the search alone; the numeric classes of tests/test_ranges.py (offsets,
scales over each dtype's range, collinear and coplanar sets) to the optimum of an exact
copy (``test_reorder_over_the_numeric_classes``).
"""

from __future__ import annotations

import gzip
import importlib.util
import itertools
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_ranges import EPS, MAX_OFFSET_EXP, SCALE_EXPS, grid_points, quarter_turn

import shapematch as sm
from reference import rotation, umeyama
from shapematch import _reorder, _reorder_starts
from shapematch.io import read_points

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import fetch_rmsd_resources  # noqa: E402

NOISE = 0.01
SEEDS = range(20)


# --- molecules built from geometry ------------------------------------------------------


def methane():
    h = 1.09 / np.sqrt(3) * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    return ["C"] + ["H"] * 4, np.vstack([np.zeros(3), h])


def sf6():
    f = 1.56 * np.vstack([np.eye(3), -np.eye(3)])
    return ["S"] + ["F"] * 6, np.vstack([np.zeros(3), f])


def benzene():
    a = np.arange(6) * np.pi / 3
    ring = np.column_stack([np.cos(a), np.sin(a), np.zeros(6)])
    return ["C"] * 6 + ["H"] * 6, np.vstack([1.39 * ring, (1.39 + 1.09) * ring])


def adamantane():
    """C10H16 as a piece of the diamond lattice: CH carbons on one sublattice (a
    tetrahedron), CH2 carbons on the other (an octahedron), C-C 1.54 Å; a hydrogen, 1.09 Å
    out, wherever the lattice has a neighbour the molecule lacks."""
    bonds = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    octahedron = np.vstack([2 * np.eye(3, dtype=int), -2 * np.eye(3, dtype=int)])
    carbons = {tuple(p): 1 for p in bonds} | {tuple(p): -1 for p in octahedron}
    unit = 1.54 / np.sqrt(3)
    c, h = [], []
    for p, side in carbons.items():
        c.append(unit * np.array(p))
        for b in side * bonds:
            if tuple(np.array(p) + b) not in carbons:
                h.append(unit * np.array(p) + 1.09 * b / np.sqrt(3))
    return ["C"] * len(c) + ["H"] * len(h), np.vstack([c, h])


def hexane():
    """All-anti n-hexane: a planar zigzag of carbons (1.54 Å, tetrahedral angles), two
    hydrogens above and below the plane on each carbon and one more on each end carbon, in
    the plane along the continued zigzag."""
    tetra = np.arccos(-1 / 3)
    dx, dy = 1.54 * np.sin(tetra / 2), 1.54 * np.cos(tetra / 2)
    chain = np.array([[k * dx, (k % 2) * dy, 0.0] for k in range(-1, 7)])  # two virtual ends
    normal = np.array([0.0, 0.0, 1.0])
    h = []
    for k in range(1, 7):
        a, b = chain[k - 1] - chain[k], chain[k + 1] - chain[k]
        out = -(a + b) / np.linalg.norm(a + b)
        for s in (1, -1):
            h.append(chain[k] + 1.09 * (np.cos(tetra / 2) * out + s * np.sin(tetra / 2) * normal))
        if k in (1, 6):
            end = a if k == 1 else b
            h.append(chain[k] + 1.09 * end / np.linalg.norm(end))
    return ["C"] * 6 + ["H"] * len(h), np.vstack([chain[1:7], h])


BUILT = {"methane": methane, "SF6": sf6, "adamantane": adamantane, "n-hexane": hexane}
BUILT["benzene"] = benzene


def test_built_molecules_have_their_geometry():
    for name, make in BUILT.items():
        elements, x = make()
        d = np.linalg.norm(x[:, None] - x[None], axis=-1)[np.triu_indices(len(x), 1)]
        assert d.min() > 1.0, name  # no atoms on top of each other
    elements, x = adamantane()
    assert elements.count("C") == 10 and elements.count("H") == 16
    elements, x = hexane()
    assert elements.count("H") == 14
    for make in (methane, sf6, adamantane):  # spherical tops: three equal moments
        v = sm.principal_axes(make()[1]).variances
        assert np.allclose(v, v[0], rtol=1e-12)


# --- the protocol -------------------------------------------------------------------------


def scrambled(elements, x, seed: int, noise: float = NOISE):
    """A copy: shuffled within elements, turned, moved, noisy. Returns its elements, its
    points and the true permutation (copy[true[i]] is atom i)."""
    rng = np.random.default_rng(seed)
    elements = np.asarray(elements)
    order = np.arange(len(x))
    for el in np.unique(elements):
        idx = np.flatnonzero(elements == el)
        order[idx] = rng.permutation(idx)
    moved = x @ rotation(3, rng).T + rng.uniform(-5, 5, 3)
    moved = moved + rng.normal(scale=noise, size=x.shape)
    return elements[order], moved[order], np.argsort(order)


def true_rmsd(x, y) -> float:
    return float(umeyama(x, y)[3])


def ours(elements, x, target_elements, y, **kw):
    found = sm.reorder(x, y, elements=(elements, target_elements), **kw)
    p = found.permutation
    assert np.array_equal(np.sort(p), np.arange(len(x)))
    assert np.array_equal(np.asarray(target_elements)[p], np.asarray(elements))
    # The alignment is that of the matching, and its RMSD the reference's.
    assert float(found.alignment.rmsd) == pytest.approx(true_rmsd(x, y[p]), rel=1e-9, abs=1e-12)
    return true_rmsd(x, y[p])


def peer(elements, x, target_elements, y):
    rmsd = pytest.importorskip("rmsd")

    def numbers(els):
        return np.array([int(e) if e.isdigit() else rmsd.int_atom(e) for e in els])

    view = rmsd.reorder_inertia_hungarian(
        numbers(elements), numbers(target_elements), x.copy(), y.copy()
    )
    return true_rmsd(x, y[view])


def recovered(found: float, truth: float) -> bool:
    """Noise level: the true matching's RMSD, or another matching's within 1 % of it (the
    symmetric copies of a nearly symmetric molecule, such as C60 written to 0.001 Å; a
    wrong matching is off by tenths of an ångström)."""
    return found <= truth * 1.01


@pytest.mark.parametrize("name", BUILT)
def test_built_molecules(name):
    elements, x = BUILT[name]()
    for seed in SEEDS:
        te, y, true = scrambled(elements, x, seed)
        truth = true_rmsd(x, y[true])
        assert truth < 2 * NOISE
        # The ideal geometry is symmetric: a symmetric matching ties with the true one.
        assert ours(elements, x, te, y) <= truth + 1e-12, (name, seed)


def test_peer_failures():
    """The docstring's table: rmsd 1.7's inertia-hungarian fails on the spherical tops and
    n-hexane, where ours (test_built_molecules) does not. Which copies it fails on depends
    on the eigenvectors LAPACK picks for equal moments, so at least half the table's count
    is asserted, each failure a wrong matching (tenths of an ångström, not noise)."""
    measured = {"methane": 10, "SF6": 9, "adamantane": 19, "n-hexane": 14}
    for name, count in measured.items():
        elements, x = BUILT[name]()
        fails = []
        for seed in SEEDS:
            te, y, true = scrambled(elements, x, seed)
            found, truth = peer(elements, x, te, y), true_rmsd(x, y[true])
            if not recovered(found, truth):
                fails.append(found)
        assert len(fails) >= count // 2, name
        assert min(fails) > 0.2, name


def test_noise_on_both_copies():
    """Both copies noisy: equal moments are split by noise, the inertia frames are
    arbitrary, and symmetric matchings no longer tie; within 1.5 times the true RMSD."""
    for name, make in BUILT.items():
        elements, x = make()
        for seed in range(10):
            te, y, true = scrambled(elements, x, seed)
            noisy = x + np.random.default_rng(1000 + seed).normal(scale=NOISE, size=x.shape)
            truth = true_rmsd(noisy, y[true])
            assert ours(elements, noisy, te, y) <= 1.5 * truth, (name, seed)


# --- molecules from other projects ---------------------------------------------------------


@pytest.fixture(scope="module")
def rmsd_resources() -> Path:
    return fetch_rmsd_resources.fetch()


def mdatests(name: str) -> Path:
    spec = importlib.util.find_spec("MDAnalysisTests")
    assert spec is not None and spec.submodule_search_locations, "MDAnalysisTests is needed"
    return Path(spec.submodule_search_locations[0]) / "data" / name


def test_rmsd_package_molecules(rmsd_resources):
    """Every XYZ molecule the rmsd package tests with: we recover the noise level wherever
    its inertia-hungarian does, and on the near-symmetric tops where it does not."""
    files = sorted(p for p in rmsd_resources.rglob("*.xyz") if p.name != "bad_format.xyz")
    assert len(files) >= 30
    theirs_failed = set()
    for path in files:
        pf = read_points(path)
        for seed in range(5):
            te, y, true = scrambled(pf.elements, pf.points, seed)
            truth = true_rmsd(pf.points, y[true])
            assert recovered(ours(pf.elements, pf.points, te, y), truth), (path.name, seed)
            if not recovered(peer(pf.elements, pf.points, te, y), truth):
                theirs_failed.add(path.name)
    assert {"ethane.xyz", "ethane_bond.xyz", "butane.xyz", "c6h7-int1-a.xyz"} <= theirs_failed


# Pairs of files the rmsd package reorders (conformers, or the same molecule listed in another
# order, some with atomic numbers for elements).
PAIRS = [
    ("butane.xyz", "butane_prime.xyz"),
    ("CHEMBL3039407.xyz", "CHEMBL3039407_order.xyz"),
    ("water_16.xyz", "water_16_idx.xyz"),
    ("water.xyz", "water_swapped.xyz"),
    ("issue93/a.xyz", "issue93/b.xyz"),
    ("issue93/a.xyz", "issue93/c.xyz"),
    ("issue93/a.xyz", "issue93/d.xyz"),
    ("issue78/a.xyz", "issue78/b.xyz"),
    ("c6h7-int1-a.xyz", "c6h7-int1-b.xyz"),
    ("c6h7-int2-t.xyz", "c6h7-int2-t-b.xyz"),
    ("ethane-1-2-diolate_a.xyz", "ethane-1-2-diolate_b.xyz"),
    ("SF2HClBrI-a.xyz", "SF2HClBrI-b-nxnz.xyz"),
    ("ethane.xyz", "ethane_bond.xyz"),
]


@pytest.mark.parametrize(("a", "b"), PAIRS, ids=[f"{a}-{b}" for a, b in PAIRS])
def test_rmsd_package_pairs(rmsd_resources, a, b):
    """No worse than its inertia-hungarian on its own pairs (no true matching known)."""
    pa, pb = read_points(rmsd_resources / a), read_points(rmsd_resources / b)
    found = ours(pa.elements, pa.points, pb.elements, pb.points)
    assert found <= peer(pa.elements, pa.points, pb.elements, pb.points) + 1e-9


def mol2(path: Path):
    """Elements (the Sybyl type before its dot) and coordinates of a one-molecule MOL2."""
    lines = path.read_text().splitlines()
    start = lines.index("@<TRIPOS>ATOM") + 1
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("@"))
    rows = [line.split() for line in lines[start:end] if line.strip()]
    return [r[5].split(".")[0] for r in rows], np.array([[float(v) for v in r[2:5]] for r in rows])


def test_mdanalysis_molecules(tmp_path):
    """C60 (icosahedral: every frame is an inertia frame), a PDB mixture of four small
    molecules, two MOL2 ligands."""
    c60 = tmp_path / "fullerene.pdb"
    c60.write_bytes(gzip.decompress(mdatests("fullerene.pdb.gz").read_bytes()))
    molecules = []
    for path in (c60, mdatests("water_methane_acetic-acid_ammonia.pdb")):
        pf = read_points(path)
        molecules.append((path.name, pf.elements, pf.points))
    for name in ("zinc_856218.mol2", "Molecule.mol2"):
        molecules.append((name, *mol2(mdatests("mol2") / name)))
    assert len(molecules[0][1]) == 60 and set(molecules[0][1]) == {"C"}
    for name, elements, x in molecules:
        for seed in range(5):
            te, y, true = scrambled(elements, x, seed)
            truth = true_rmsd(x, y[true])
            assert recovered(ours(elements, x, te, y), truth), (name, seed)


# --- small near-symmetric tops against brute force ---------------------------------------


def centred_on(centre, ligand, directions, bond):
    """A centre atom at the origin and ligands ``bond`` out along ``directions``."""
    u = np.asarray(directions, dtype=float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return [centre] + [ligand] * len(u), np.vstack([np.zeros(3), bond * u])


TETRAHEDRON = [[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]
TRIGONAL = [[np.cos(a), np.sin(a), 0.0] for a in 2 * np.pi * np.arange(3) / 3]
# Ideal coordinates: sulfate and phosphate as the chemical component dictionary gives them
# (SO4, PO4: moments 1.8e-3 apart, not quite a regular tetrahedron), the others built from
# bond lengths (Å) and the ideal angles.
SMALL_TOPS = {
    "SO4": (
        ["S", "O", "O", "O", "O"],
        [[0, 0, 0], [0, -1.201, -0.850], [0, 1.201, -0.850], [-1.201, 0, 0.850], [1.201, 0, 0.850]],
    ),
    "PO4": (
        ["P", "O", "O", "O", "O"],
        [[0, 0, 0], [0, -1.288, -0.911], [0, 1.288, -0.911], [-1.288, 0, 0.911], [1.288, 0, 0.911]],
    ),
    "CH4": methane(),
    "NH4+": centred_on("N", "H", TETRAHEDRON, 1.03),
    "CCl4": centred_on("C", "Cl", TETRAHEDRON, 1.77),
    "SF6": sf6(),
    "XeF4 (square planar)": centred_on(
        "Xe", "F", [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], 1.95
    ),
    "PF5 (trigonal bipyramid)": (
        ["P"] + ["F"] * 5,
        np.vstack([np.zeros(3), 1.53 * np.array(TRIGONAL), [[0, 0, 1.58], [0, 0, -1.58]]]),
    ),
    # Eight ligands of one element: 8! matchings, the most that are all fitted.
    "cube XF8": centred_on("X", "F", list(itertools.product([1, -1], repeat=3)), 1.9),
}


def kabsch_rmsds(x, ys):
    """Proper-rotation Kabsch RMSD of ``x`` onto each of ``ys`` ``(k, n, 3)``: float64 NumPy,
    batched SVD."""
    xc = x - x.mean(axis=0)
    yc = ys - ys.mean(axis=1, keepdims=True)
    u, sv, vt = np.linalg.svd(np.swapaxes(yc, 1, 2) @ xc)
    sign = np.sign(np.linalg.det(u @ vt))
    trace = sv[:, 0] + sv[:, 1] + sign * sv[:, 2]
    e = np.square(xc).sum() + np.square(yc).sum(axis=(1, 2)) - 2 * trace
    return np.sqrt(np.maximum(e, 0) / len(x))


def brute_force(elements, x, target_elements, y) -> float:
    """The least RMSD over every permutation within elements (itertools.permutations of
    each element's target atoms, every combination of them)."""
    elements, target_elements = np.asarray(elements), np.asarray(target_elements)
    perms = np.zeros((1, len(x)), dtype=np.int64)
    for e in np.unique(elements):
        src_idx, tgt_idx = np.flatnonzero(elements == e), np.flatnonzero(target_elements == e)
        choices = np.array(list(itertools.permutations(tgt_idx)))
        perms = np.repeat(perms, len(choices), axis=0)
        perms[:, src_idx] = np.tile(choices, (len(perms) // len(choices), 1))
    return float(kabsch_rmsds(x, y[perms]).min())


@pytest.mark.parametrize("name", SMALL_TOPS)
@pytest.mark.parametrize("path", ["enumeration", "search"])
def test_small_tops_reach_the_brute_force_optimum(name, path, monkeypatch):
    """Shuffled, turned, 0.01 Å of noise on the copy (and on both): every matching fitted
    (the default here, the atoms of each element being few) is the exact optimum; the search
    (forced: no enumeration) is within 1 % of it, the near-equal moments (SO4's, or split by
    noise on both copies) sampled as the spherical or symmetric top they nearly are."""
    if path == "search":
        monkeypatch.setattr(_reorder, "EXHAUSTIVE", 0)
    elements, x = SMALL_TOPS[name]
    x = np.asarray(x, dtype=float)
    # The cube's brute force fits 8! matchings a copy: four copies of it.
    for seed in SEEDS if name != "cube XF8" else range(4):
        te, y, _ = scrambled(elements, x, seed)
        noisy = x + np.random.default_rng(1000 + seed).normal(scale=NOISE, size=x.shape)
        for source in (x, noisy):
            best = brute_force(elements, source, te, y)
            found = ours(elements, source, te, y)
            if path == "enumeration":
                assert found <= best * (1 + 1e-9) + 1e-15, (name, seed)
            else:
                assert found <= 1.01 * best, (name, seed, found / best)


def test_enumeration_bound():
    """Up to 8! matchings within elements every one is fitted, beyond them the search runs."""
    calls = []

    def spy(*args):
        calls.append(args)
        return enumerate_all(*args)

    enumerate_all = _reorder._enumerate
    elements, x = SMALL_TOPS["cube XF8"]
    x = np.asarray(x, dtype=float)
    y = x[::-1] + 1.0
    with pytest.MonkeyPatch.context() as m:
        m.setattr(_reorder, "_enumerate", spy)
        sm.reorder(x, y, elements=(elements, elements[::-1]))
        assert len(calls) == 1
        sm.reorder(x, y)  # 9! without elements
        assert len(calls) == 1
    # The permutation table is every permutation once.
    for m_ in range(1, 9):
        table = _reorder._permutations(m_)
        assert sorted(map(tuple, table)) == list(itertools.permutations(range(m_)))


# --- the numeric range -------------------------------------------------------------------


def test_far_from_the_origin_and_at_extreme_scales():
    """An exact copy listed backwards, 4e6 from the origin or scaled to 1e±160 and beyond,
    and a 2D cloud 100 m across at UTM-like offsets: the optimum (RMSD 0), as align gets it,
    no error, no warning."""
    elements, x = adamantane()
    rng = np.random.default_rng(7)
    cloud = rng.uniform(-50, 50, (50, 2))
    cases = [(elements, x, x + 4e6, 1.0), (None, cloud, cloud + np.array([5e5, 5e6]), 1.0)]
    for f in (1e160, 1e300, 1e-170, 1e-300):
        cases.append((elements, x, x * f, f))
    for els, base, points, size in cases:
        backwards = points[::-1]
        kw = {} if els is None else {"elements": (els, els[::-1])}
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            found = sm.reorder(points, backwards, **kw)
        assert true_rmsd(base, base[::-1][found.permutation]) < 1e-9
        assert float(found.alignment.rmsd) <= 1e-9 * size * np.abs(base).max()


def test_invariant_to_powers_of_two_and_translations():
    """The search runs on sets centred and scaled by a power of two: a pair scaled by any
    power of two gives the very same permutation, moved far off (a million times its size)
    the same one."""
    elements, x = hexane()
    te, y, _ = scrambled(elements, x, 3, noise=0.1)
    x = x + np.random.default_rng(3).normal(scale=0.1, size=x.shape)  # no symmetric ties
    want = sm.reorder(x, y, elements=(elements, te)).permutation
    for k in (-1000, -500, -60, -1, 1, 60, 500, 1000):
        f = 2.0**k
        got = sm.reorder(x * f, y * f, elements=(elements, te)).permutation
        np.testing.assert_array_equal(got, want, err_msg=f"2^{k}")
    for offset in (1e3, 1e6):
        moved = sm.reorder(x + offset, y - offset, elements=(elements, te)).permutation
        np.testing.assert_array_equal(moved, want, err_msg=f"offset {offset}")


def class_rows():
    """test_ranges' numeric classes: offsets to 2^40 (2^16 in float32), scales over each
    dtype's range, collinear and coplanar sets, in 2D and 3D, each dtype."""
    rows = []
    for dtype in (np.float32, np.float64):
        for d in (2, 3):
            for k in range(0, MAX_OFFSET_EXP[dtype] + 1, 4):
                rows.append((dtype, d, f"offset 2^{k}", 1.0, 2.0**k))
            for k in SCALE_EXPS[dtype]:
                rows.append((dtype, d, f"scale 2^{k}", 2.0**k, 0.0))
        for name in ("collinear", "coplanar"):
            rows.append((dtype, 3, name, 1.0, 0.0))
    return rows


@pytest.mark.parametrize("elements", [None, "three of four"])
@pytest.mark.parametrize(
    ("dtype", "d", "kind", "scale", "offset"),
    class_rows(),
    ids=[f"{r[0].__name__}-{r[1]}d-{r[2]}" for r in class_rows()],
)
def test_reorder_over_the_numeric_classes(dtype, d, kind, scale, offset, elements):
    """A shuffled exact copy (an exact quarter turn, moved) in each class: the permutation
    found is the optimum, RMSD 0 to the dtype's rounding relative to the size, and undoes
    the shuffle (the copy's rows in the source's order); no NumPy or SciPy warning. Both
    paths: without elements (12! matchings: the search), with three elements of four atoms
    each (24³: every matching fitted)."""
    rng = np.random.default_rng(40 + d)
    if kind == "collinear":
        base = (np.arange(12) - 5.5)[:, None] / 8 * np.array([1.0, 0.5, 0.25])  # exact
    elif kind == "coplanar":
        base = np.hstack([grid_points(rng, 12, 2), np.zeros((12, 1))])
    else:
        base = grid_points(rng, 12, d)
    moved = base @ quarter_turn(d).T
    order = rng.permutation(12)
    src = (base * scale + offset * np.array([1.0, -1.0, 0.5][:d])).astype(dtype)
    tgt = (moved * scale + offset * np.array([-0.5, 1.0, 1.0][:d])).astype(dtype)[order]
    assert np.array_equal(
        (src.astype(np.float64) - offset * np.array([1.0, -1.0, 0.5][:d])) / scale, base
    )
    kw = {}
    if elements:
        els = np.repeat(["C", "H", "O"], 4)
        kw["elements"] = (els, els[order])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        found = sm.reorder(src, tgt, **kw)
        batched = sm.reorder(src, np.stack([tgt, tgt]), **kw)
    p = found.permutation
    assert np.array_equal(np.sort(p), np.arange(12))
    assert true_rmsd(base, moved[order][p]) <= 1e-12
    # Where the set has no symmetry the permutation is the shuffle undone (its rows: ties
    # between equal points aside); the line and the plane map onto themselves other ways.
    if kind not in ("collinear", "coplanar"):
        np.testing.assert_array_equal(tgt[p], tgt[np.argsort(order)])
    rho = scale * np.sqrt(np.square(base - base.mean(0)).sum(1).mean())
    assert float(found.alignment.rmsd) <= 100 * EPS[dtype] * rho
    assert np.array_equal(batched.permutation, np.stack([p, p]))


def test_starts_bounds():
    """``starts``, the one option that bounds the work: 0, 1 and MAX_STARTS (10,000) return,
    within seconds; more is a ValueError before any work, as a count or as rotations."""
    assert _reorder_starts.MAX_STARTS == 10_000  # the documented largest
    elements, x = hexane()
    te, y, true = scrambled(elements, x, 5)
    truth = true_rmsd(x, y[true])
    for k in (0, 1, _reorder_starts.MAX_STARTS):
        for starts in (k, rotation_stack(k)):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                found = sm.reorder(x, y, elements=(elements, te), starts=starts)
            assert time.perf_counter() - t0 < 60  # a hang guard, not a timing
            assert recovered(true_rmsd(x, y[found.permutation]), truth)
    too_many = _reorder_starts.MAX_STARTS + 1
    for starts in (too_many, 10**18, rotation_stack(too_many)):
        with pytest.raises(ValueError, match=r"starts must .* 10000"):
            sm.reorder(x, y, elements=(elements, te), starts=starts)


def rotation_stack(k: int) -> np.ndarray:
    """``k`` rotations: quarter turns about z, cycling."""
    turns = np.stack([np.linalg.matrix_power(quarter_turn(3), i) for i in range(4)])
    return turns[np.arange(k) % 4]


# --- API ----------------------------------------------------------------------------------


def test_batched_is_each_item_alone():
    elements, x = adamantane()
    copies = [scrambled(elements, x, seed) for seed in range(4)]
    te = copies[0][0]
    # The same elements for every conformer: one copy's order, the others' noise.
    frames = np.stack([y[np.argsort(true)][copies[0][2]] for _, y, true in copies])
    found = sm.reorder(x, frames, elements=(elements, te))
    assert found.permutation.shape == (4, len(x))
    assert found.alignment.rotation.shape == (4, 3, 3)
    for k in range(4):
        alone = sm.reorder(x, frames[k], elements=(elements, te))
        assert np.array_equal(found.permutation[k], alone.permutation)
        for got, want in zip(found.alignment, alone.alignment):
            np.testing.assert_array_equal(got[k], want)
    # The reverse: many sources onto one target; and a batch shape of two axes.
    back = sm.reorder(frames, x, elements=(te, elements))
    assert back.permutation.shape == (4, len(x))
    grid = sm.reorder(x, frames.reshape(2, 2, len(x), 3), elements=(elements, te))
    assert np.array_equal(grid.permutation.reshape(4, -1), found.permutation)
    assert grid.alignment.rmsd.shape == (2, 2)
    empty = sm.reorder(x, frames[:0], elements=(elements, te))
    assert empty.permutation.shape == (0, len(x)) and empty.alignment.rmsd.shape == (0,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_2d_and_dtypes(dtype):
    """A regular hexagon and its centre (six equal rotations of the plane) and a random
    cloud, in 2D; float32 in, float32 alignment out."""
    a = np.arange(6) * np.pi / 3
    hexagon = np.vstack([np.zeros(2), np.column_stack([np.cos(a), np.sin(a)])])
    rng = np.random.default_rng(3)
    for x in (hexagon, rng.standard_normal((40, 2))):
        for seed in range(10):
            r = np.random.default_rng(seed)
            order = r.permutation(len(x))
            y = (x @ rotation(2, r).T + 3.0 + r.normal(scale=NOISE, size=x.shape))[order]
            found = sm.reorder(x.astype(dtype), y.astype(dtype))
            assert found.alignment.rotation.dtype == dtype
            truth = true_rmsd(x, y[np.argsort(order)])
            assert recovered(true_rmsd(x, y[found.permutation]), truth)


def test_reflection_matches_a_mirror_image():
    """SF2HClBrI is chiral: its mirror image matches only with reflection=True."""
    elements, x = mol2_free_chiral()
    mirrored = x * [1.0, 1.0, -1.0]
    te, y, _ = scrambled(elements, mirrored, 0)
    proper = sm.reorder(x, y, elements=(elements, te))
    improper = sm.reorder(x, y, elements=(elements, te), reflection=True)
    assert np.linalg.det(improper.alignment.rotation) < 0
    assert float(improper.alignment.rmsd) < 2 * NOISE < float(proper.alignment.rmsd)
    assert float(umeyama(x, y[improper.permutation], reflection=True)[3]) == pytest.approx(
        float(improper.alignment.rmsd), rel=1e-9
    )


def mol2_free_chiral():
    """A chiral tetrahedral centre C with four different substituents (F, Cl, Br, I)."""
    bonds = {"F": 1.35, "Cl": 1.77, "Br": 1.94, "I": 2.14}
    dirs = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3)
    return ["C", *bonds], np.vstack([np.zeros(3), [b * u for b, u in zip(bonds.values(), dirs)]])


def test_starts():
    elements, x = hexane()
    te, y, true = scrambled(elements, x, 1)
    base = sm.reorder(x, y, elements=(elements, te))
    more = sm.reorder(x, y, elements=(elements, te), starts=5)
    again = sm.reorder(x, y, elements=(elements, te), starts=5)
    assert np.array_equal(more.permutation, again.permutation)  # seeded: deterministic
    assert float(more.alignment.rmsd) <= float(base.alignment.rmsd)
    # The true rotation as a start, with both sets centred, finds the true matching.
    r = umeyama(x, y[true])[0]
    given = sm.reorder(x, y, elements=(elements, te), starts=r[None])
    assert true_rmsd(x, y[given.permutation]) <= true_rmsd(x, y[true]) + 1e-12
    improper = r @ np.diag([1.0, 1.0, -1.0])
    sm.reorder(x, y, elements=(elements, te), starts=improper[None], reflection=True)
    for bad, message in (
        (improper[None], "reflection"),
        (2 * r[None], "not a rotation"),
        (r, "shape"),
        (np.full((1, 3, 3), np.nan), "NaN"),
        (-1, "from 0 to 10000"),
    ):
        with pytest.raises(ValueError, match=message):
            sm.reorder(x, y, elements=(elements, te), starts=bad)
    with pytest.raises(TypeError, match="bool"):
        sm.reorder(x, y, starts=True)


def test_bad_input():
    elements, x = methane()
    y = x[::-1] + 1.0
    te = elements[::-1]
    with pytest.raises(ValueError, match="same number of points"):
        sm.reorder(x, y[:4])
    with pytest.raises(ValueError, match=r"shape \(\.\.\., n, 2\) or"):
        sm.reorder(x[:, :1], y[:, :1])
    with pytest.raises(ValueError, match="no points"):
        sm.reorder(x[:0], y[:0])
    bad = y.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"target\[2\]: point is NaN or infinite"):
        sm.reorder(x, bad, elements=(elements, te))
    with pytest.raises(ValueError, match=r"differ: 'C' is the element of 1 source atoms and 2"):
        sm.reorder(x, y, elements=(elements, ["C", "H", "H", "H", "C"]))
    with pytest.raises(ValueError, match="'C' is the element of 1 source atoms and 0 target"):
        sm.reorder(x, y, elements=(elements, ["N", "H", "H", "H", "H"]))
    with pytest.raises(ValueError, match=r"target elements must have shape \(5,\)"):
        sm.reorder(x, y, elements=(elements, te[:4]))
    with pytest.raises(TypeError, match="pair"):
        sm.reorder(x, y, elements=elements)
    with pytest.raises(TypeError, match="both be strings or both integers"):
        sm.reorder(x, y, elements=(elements, [6, 1, 1, 1, 1]))
    with pytest.raises(TypeError, match="strings or integers"):
        sm.reorder(x, y, elements=(np.ones(5), np.ones(5)))
    with pytest.raises(TypeError, match="reflection"):
        sm.reorder(x, y, reflection="yes")
    # Integer elements work like strings.
    found = sm.reorder(x, y, elements=([6, 1, 1, 1, 1], [1, 1, 1, 1, 6]))
    assert found.permutation[0] == 4


def test_missing_scipy_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "scipy.optimize", None)
    with pytest.raises(ImportError, match=r"shapematch\[apps\]"):
        sm.reorder(np.eye(3), np.eye(3))


# --- command line -------------------------------------------------------------------------


def write_xyz(path: Path, elements, *frames):
    out = []
    for x in frames:
        rows = [f"{e} {a:.6f} {b:.6f} {c:.6f}" for e, (a, b, c) in zip(elements, x)]
        out += [str(len(x)), "a molecule", *rows]
    path.write_text("\n".join(out) + "\n")


def test_cli_xyz(tmp_path):
    from test_cli import run

    elements, x = adamantane()
    te, y, _ = scrambled(elements, x, 2)
    write_xyz(tmp_path / "a.xyz", elements, x, x + 0.5)  # two frames, both written
    write_xyz(tmp_path / "b.xyz", te, y)
    p = run("align", tmp_path / "a.xyz", tmp_path / "b.xyz", "--reorder", "--json")
    report = json.loads(p.stdout)
    src, tgt = read_points(tmp_path / "a.xyz"), read_points(tmp_path / "b.xyz")
    found = sm.reorder(src.points, tgt.points, elements=(src.elements, tgt.elements))
    assert report["permutation"] == found.permutation.tolist()
    assert report["rmsd_after"] == pytest.approx(float(found.alignment.rmsd), rel=1e-9)
    assert "reordered: " in p.stderr
    # -o: the source's lines in the target's order, each line itself but its coordinates.
    run("align", tmp_path / "a.xyz", tmp_path / "b.xyz", "--reorder", "-o", tmp_path / "o.xyz")
    out = read_points(tmp_path / "o.xyz")
    assert np.array_equal(out.elements, tgt.elements)
    assert np.abs(out.points - tgt.points).max() < 5 * NOISE
    inverse = np.argsort(found.permutation)
    np.testing.assert_allclose(out.points, found.alignment.apply(src.points)[inverse], atol=1e-12)
    second = read_points(tmp_path / "o.xyz", frame=1).points
    np.testing.assert_allclose(second, found.alignment.apply(src.points + 0.5)[inverse], atol=1e-9)


def test_cli_pdb_moves_whole_records(tmp_path):
    from test_cli import run

    source = mdatests("water_methane_acetic-acid_ammonia.pdb")
    lines = source.read_text().splitlines()
    records = [i for i, line in enumerate(lines) if line.startswith(("ATOM", "HETATM"))]
    pf = read_points(source)
    assert len(pf.points) == len(records) == 19  # hydrogens all named H, all kept
    _, y, true = scrambled(pf.elements, pf.points, 4)
    order = true.argsort()  # the target's atom j is the source's atom order[j]
    target = list(lines)
    for j, i in enumerate(records):
        line = lines[records[order[j]]]
        target[i] = line[:30] + "".join(f"{v:8.3f}" for v in y[j]) + line[54:]
    (tmp_path / "t.pdb").write_text("\n".join(target) + "\n")
    run("align", source, tmp_path / "t.pdb", "--reorder", "-o", tmp_path / "o.pdb")
    tf = read_points(tmp_path / "t.pdb")
    found = sm.reorder(pf.points, tf.points, elements=(pf.elements, tf.elements))
    inverse = np.argsort(found.permutation)
    moved = found.alignment.apply(pf.points)
    out = (tmp_path / "o.pdb").read_text().splitlines()
    # Record j is the source's record inverse[j], whole, with its coordinates moved.
    for j, i in enumerate(records):
        want = lines[records[inverse[j]]]
        assert out[i][:30] == want[:30] and out[i][54:] == want[54:]
        np.testing.assert_allclose(
            [float(out[i][c : c + 8]) for c in (30, 38, 46)], moved[inverse[j]], atol=5e-4
        )
    assert [out[i] for i in range(len(out)) if i not in records] == [
        lines[i] for i in range(len(lines)) if i not in records
    ]


def test_cli_points_without_elements_and_failures(tmp_path):
    from test_cli import fail, run

    rng = np.random.default_rng(1)
    x = rng.standard_normal((30, 3))
    order = rng.permutation(30)
    np.savetxt(tmp_path / "a.txt", x)
    np.save(tmp_path / "b.npy", (x @ rotation(3, rng).T)[order])
    p = run("align", tmp_path / "a.txt", tmp_path / "b.npy", "--reorder", "--json")
    assert "names no elements" in p.stderr
    assert json.loads(p.stdout)["permutation"] == np.argsort(order).tolist()
    run("align", tmp_path / "b.npy", tmp_path / "a.txt", "--reorder", "-o", tmp_path / "o.npy")
    np.testing.assert_allclose(np.load(tmp_path / "o.npy"), x, atol=1e-9)
    fail("align", tmp_path / "a.txt", tmp_path / "b.npy", "--reorder", "--scale", pattern="--scale")
    elements, m = methane()
    write_xyz(tmp_path / "m.xyz", elements, m)
    write_xyz(tmp_path / "n.xyz", ["N", *elements[1:]], m)
    fail("align", tmp_path / "m.xyz", tmp_path / "n.xyz", "--reorder", pattern="'C' is the")
    (tmp_path / "m.obj").write_text("".join(f"v {a} {b} {c}\n" for a, b, c in m) + "f 1 2 3\n")
    fail(
        "align",
        *(tmp_path / "m.obj", tmp_path / "m.xyz", "--reorder", "-o", tmp_path / "o.obj"),
        pattern="not OBJ",
    )
    assert not (tmp_path / "o.obj").exists()
