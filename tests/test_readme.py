"""Every code block of README.md works as written: the Python blocks run in order in one
namespace (each builds on the ones above it, as a reader copying them would), and every line
of its shell block is a target of the Makefile. What the examples claim is checked on what
they computed."""

from __future__ import annotations

import re

import numpy as np
import pytest
from doc_blocks import ROOT, blocks

import shapematch as sm

README = ROOT / "README.md"


def test_every_block_is_accounted_for():
    found = blocks(README.read_text())
    assert {lang for lang, _ in found} == {"python", "sh"}
    assert sum(lang == "sh" for lang, _ in found) == 1  # the set-up block


def test_the_set_up_lines_are_make_targets():
    """The set-up block is one `make TARGET` per line, each a target of the Makefile (they
    build the project and its virtual environment, which the tests run inside, so they are
    not run here: tests/test_cli.py runs `shapematch demo`, tests/test_docs.py checks what
    `make docs` wrote)."""
    makefile = (ROOT / "Makefile").read_text()
    (code,) = [c for lang, c in blocks(README.read_text()) if lang == "sh"]
    targets = []
    for line in code.splitlines():
        make, target = line.split()[:2]
        assert make == "make" and re.search(rf"^{target}:", makefile, flags=re.M), line
        targets.append(target)
    assert targets[:2] == ["demo", "test"]


@pytest.fixture(scope="module")
def namespace(tmp_path_factory):
    ns: dict = {}
    for k, code in enumerate(c for lang, c in blocks(README.read_text()) if lang == "python"):
        exec(compile(code, f"README.md python block {k + 1}", "exec"), ns)
    return ns


def test_the_alignment_recovers_the_motion(namespace):
    fit, turn = namespace["fit"], namespace["turn"]
    assert np.allclose(fit.rotation, turn, atol=1e-12)
    assert np.isclose(fit.scale, 1.5) and np.allclose(fit.translation, (1.0, 2.0, 3.0))
    assert np.allclose(namespace["aligned"], namespace["target"], atol=1e-12)


def test_the_trajectory_numbers(namespace):
    frames, target = namespace["frames"], namespace["target"]
    per_frame, pairs = namespace["per_frame"], namespace["pairs"]
    assert per_frame.shape == (500,) and abs(per_frame.mean() - 0.05 * 3**0.5) < 0.005  # σ√3
    assert pairs.shape == (500 * 499 // 2,) and pairs.dtype == np.float32
    assert np.isclose(pairs[0], sm.rmsd(frames[0], frames[1]), rtol=1e-5)
    assert np.allclose(sm.rmsd(namespace["moved"], target, superpose=False), per_frame)


def test_the_registration_finds_the_pose(namespace):
    reg, turn = namespace["reg"], namespace["turn"]
    assert np.allclose(reg.rotation, turn.T, atol=1e-9), reg.status
    assert np.allclose(reg.translation, -0.5 * turn.T.sum(axis=1), atol=1e-9)


def test_the_shape_analysis(namespace):
    gpa = namespace["gpa"]
    assert gpa.aligned.shape == (100, 18, 2) and np.all(gpa.distances < 0.2)
    assert namespace["tangent"].shape == (100, 18, 2)


def test_the_soft_square_lands(namespace):
    y = namespace["world"].positions[:, 1]
    assert np.all(np.isfinite(y)) and y.min() > -0.02 and y.max() < 0.5


def test_the_decompositions(namespace):
    a, U, S, Vh = (namespace[k] for k in ("a", "U", "S", "Vh"))
    rec = (U[:100] * S[:100, None, :]) @ Vh[:100]
    assert np.allclose(rec, a[:100], atol=1e-4)
    assert np.allclose(namespace["R"] @ namespace["stretch"], a, atol=1e-4)


def test_dask_gives_the_same_bits(namespace):
    assert np.array_equal(namespace["values"], namespace["per_frame"])
