"""Every code block of the site's own pages (docs/index.md, docs/guides/, docs/reference/)
works as written, as a reader following the page would run it: in a fresh folder holding the
molecular pages' `top.pdb` and `traj.xtc`, the Python blocks in order in one namespace, each
`shapematch ...` shell line as a command, each `pip install` line naming an extra that exists;
synopsis blocks name only options their commands have, and the Rust block is the crate
documentation's example (which `cargo test` runs). What a page claims is then checked on what
it computed and wrote."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from doc_blocks import (
    ROOT,
    blocks,
    check_pip_line,
    check_synopsis,
    crate_doc_example,
    run_command,
)

import shapematch as sm

DOCS = ROOT / "docs"
PAGES = sorted(
    p.relative_to(DOCS).as_posix()
    for p in [DOCS / "index.md", *DOCS.glob("guides/*.md"), *DOCS.glob("reference/*.md")]
)

#: Shell blocks that are synopses of the commands, by their first line.
SYNOPSES = {"shapematch demo [--out DIR]"}


def run_page(page: str, folder: Path) -> dict:
    """Run every block of `page` in `folder`; the Python namespace it leaves."""
    namespace: dict = {}
    for k, (lang, code) in enumerate(blocks((DOCS / page).read_text(encoding="utf-8"))):
        if lang == "python":
            exec(compile(code, f"docs/{page}, block {k + 1}", "exec"), namespace)
        elif lang == "rust":
            assert code == crate_doc_example(), f"docs/{page}: not the crate doc's example"
        elif lang == "sh" and code.splitlines()[0] in SYNOPSES:
            assert check_synopsis(code) >= {"demo", "align", "rmsd"}
        elif lang == "sh":
            for line in code.splitlines():
                if line.startswith("pip "):
                    check_pip_line(line)
                else:
                    run_command(line, folder)
        else:
            raise AssertionError(f"docs/{page}: a {lang or 'plain'} block nobody checks")
    return namespace


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A fresh folder with `top.pdb` and `traj.xtc`: MDAnalysisTests' adenylate kinase (a dev
    requirement; its data folder located without importing MDAnalysis)."""
    spec = importlib.util.find_spec("MDAnalysisTests")
    assert spec is not None and spec.submodule_search_locations, "MDAnalysisTests is needed"
    data = Path(spec.submodule_search_locations[0]) / "data"
    (tmp_path / "top.pdb").symlink_to(data / "adk_oplsaa.pdb")
    (tmp_path / "traj.xtc").symlink_to(data / "adk_oplsaa.xtc")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _aligning(ns: dict, folder: Path) -> None:
    unicorn, lion, fit = ns["unicorn"], ns["lion"], ns["fit"]
    first = sm.align(unicorn, lion, scale=True)
    assert float(first.rmsd) < 0.5 * ns["before"]
    written = np.loadtxt(folder / "aligned.csv")
    assert np.allclose(written, first.apply(unicorn), rtol=1e-15, atol=1e-15)
    assert (folder / "aligned.png").stat().st_size > 0
    assert any((folder / "demo").glob("*.png"))
    assert np.allclose(fit.apply(ns["source"]), ns["target"])  # the similarity fit is exact


def _molecules(ns: dict, folder: Path) -> None:
    import MDAnalysis as mda
    from MDAnalysis.analysis import rms

    u = mda.Universe(str(folder / "top.pdb"), str(folder / "traj.xtc"))
    ca = u.select_atoms("name CA")
    theirs = rms.RMSD(ca, ca, ref_frame=0).run().results.rmsd[:, 2]
    assert np.allclose(ns["values"], theirs, atol=1e-4)
    visits, clusters = ns["visits"], ns["clusters"]
    assert len(set(zip(visits, clusters))) == 2  # the two states, whatever their labels
    rows = (folder / "rmsf.csv").read_text().splitlines()
    assert len(rows) == 1 + len(ca)
    assert np.load(folder / "pairs.npy").shape == (len(u.trajectory),) * 2
    assert (folder / "fitted.xtc").stat().st_size > 0


def _registration(ns: dict, folder: Path) -> None:
    turn = ns["turn"]
    for reg in (ns["reg"], ns["plane"]):
        assert np.allclose(reg.rotation, turn.T, atol=1e-9), reg.status
    found, other = ns["found"], ns["other"]
    assert sorted(found.permutation) == list(range(5)) and found.permutation[0] == 1
    assert float(found.alignment.rmsd) < 1e-12
    assert np.allclose(found.alignment.apply(ns["methane"]), other[found.permutation])
    rows = ns["backwards"].permutation
    assert rows.shape == (50, 100) and np.all(rows == np.arange(100)[::-1])
    registered = np.loadtxt(folder / "registered.csv")
    assert np.allclose(registered, ns["plane"].apply(ns["view"]), rtol=1e-12, atol=1e-12)
    assert np.allclose(registered, (ns["view"] - 0.5) @ turn, atol=1e-9)


def _shape_analysis(ns: dict, folder: Path) -> None:
    gpa = ns["gpa"]
    assert np.all(gpa.distances < 0.2) and np.isclose(np.linalg.norm(gpa.consensus), 1.0)
    assert np.load(folder / "aligned.npy").shape == (3, 18, 2)
    cov = np.cov(ns["shapes"][0].T, bias=True)
    assert np.allclose(ns["axes"].variances[0], np.linalg.eigvalsh(cov)[::-1])


def _simulation(ns: dict, folder: Path) -> None:
    y = ns["world"].positions[:, 1]
    assert np.all(np.isfinite(y)) and y.min() > -0.05
    assert (folder / "cubes.gif").stat().st_size > 0
    assert ns["kernels"].kernels.shape == (2000, 3, 3)


def _decompositions(ns: dict, folder: Path) -> None:
    a, U, S, Vh = (ns[k] for k in ("a", "U", "S", "Vh"))
    assert np.allclose((U[:100] * S[:100, None, :]) @ Vh[:100], a[:100], atol=1e-4)
    assert np.all(np.linalg.det(U[:100]) > 0)  # the rotations=True call came last
    assert ns["R"] is ns["out"][0]


def _dask(ns: dict, folder: Path) -> None:
    in_memory = sm.rmsd(ns["trajectory"].astype(np.float32), ns["reference"])
    assert np.array_equal(ns["result"], in_memory)
    written = np.loadtxt(folder / "rmsd.csv", delimiter=",", skiprows=1, usecols=-1)
    assert np.allclose(written, sm.rmsd(ns["trajectory"], ns["reference"]))
    z = ns["z"]  # the recipe's store: every CA of every frame
    assert z.shape[0] == 10 and z.shape[1:] == (214, 3)
    assert not np.any(np.asarray(z[:]) == 0)


def _torch(ns: dict, folder: Path) -> None:
    import torch

    import shapematch.torch as smt

    assert float(smt.rmsd(ns["points"].detach(), ns["target"])) < 1e-6
    assert not bool(ns["fit"].degenerate) and bool(ns["flat"].degenerate)
    # ∂θ/∂source of the square's turn: its points move about the centroid, tangentially,
    # by 1/Σ|x′|² each (Σ|x′|² = 2 for the unit square).
    centred = ns["square"] - ns["square"].mean(0)
    tangent = torch.stack([centred[:, 1], -centred[:, 0]], dim=1) / 2
    assert torch.allclose(ns["source"].grad, tangent, atol=1e-12)
    # The reference's gradient: the mean over the frames of ρ / (n e), ρ the residuals after
    # each frame's NumPy-API fit.
    frames, ref = ns["frames"].double().numpy(), ns["reference"].detach().double().numpy()
    fits = sm.align(frames, ref)
    moved = (frames - frames.mean(1, keepdims=True)) @ np.swapaxes(fits.rotation, 1, 2)
    rho = (ref - ref.mean(0)) - moved
    expected = (rho / (len(ref) * fits.rmsd[:, None, None])).mean(0)
    assert np.allclose(ns["reference"].grad.numpy(), expected, atol=1e-5)
    # svd: central differences of the NumPy API's polar factor; eigh: of NumPy's eigvalsh on
    # the lower triangle.
    a, h = ns["a"].detach().numpy(), 1e-6
    for i, j in np.ndindex(3, 3):
        d = np.zeros((3, 3))
        d[i, j] = h
        fd = (sm.polar(a + d).rotation[1, 2] - sm.polar(a - d).rotation[1, 2]) / (2 * h)
        assert abs(ns["a"].grad[i, j].item() - fd) < 1e-6  # float32
    c = ns["c"].detach().numpy()
    for i, j in [(0, 0), (1, 0), (1, 1), (0, 1)]:
        d = np.zeros((2, 2))
        d[i, j] = h
        fd = (np.linalg.eigvalsh(c + d)[1] - np.linalg.eigvalsh(c - d)[1]) / (2 * h)
        assert abs(ns["c"].grad[i, j].item() - fd) < 1e-6


#: What each page claims, checked after it ran; a page without claims has no row.
CLAIMS: dict[str, Callable[[dict, Path], None]] = {
    "guides/aligning.md": _aligning,
    "guides/molecules.md": _molecules,
    "guides/registration.md": _registration,
    "guides/shape_analysis.md": _shape_analysis,
    "guides/simulation.md": _simulation,
    "guides/decompositions.md": _decompositions,
    "guides/dask.md": _dask,
    "guides/torch.md": _torch,
}


def test_every_guide_has_its_claims_checked():
    guides = {p for p in PAGES if p.startswith("guides/")}
    assert guides == set(CLAIMS)


@pytest.mark.parametrize("page", PAGES)
def test_page_runs_as_written(page, folder):
    namespace = run_page(page, folder)
    if page in CLAIMS:
        CLAIMS[page](namespace, folder)
