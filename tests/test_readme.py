"""Every code block of README.md works as written: the Python blocks run in order in one
namespace (each builds on the ones above it, as a reader copying them would), the Rust block
is the crate documentation's example (which `cargo test` runs), and every shell block is
either checked here or listed with the reason it cannot run in a test."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from shapematch.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LIB_RS = ROOT / "crates" / "shapematch" / "src" / "lib.rs"

#: Shell blocks, by their first line, that the test cannot run, and why.
NOT_RUN = {
    "make demo   # builds everything and aligns the bundled unicorn onto the bundled lion": (
        "builds the project and its virtual environment, which the tests run inside, and runs "
        "`shapematch demo` (tests/test_cli.py) and `make test` (this test among them) and "
        "`make docs` (tests/test_docs.py checks what it wrote)"
    ),
}

#: Shell blocks that are the commands' synopses: checked against the commands' options.
SYNOPSES = {"shapematch demo [--out DIR]"}


def blocks(text: str) -> list[tuple[str, str]]:
    """(language, code) of every fenced block, in order."""
    return [
        (m.group(1), m.group(2))
        for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, flags=re.M | re.S)
    ]


def test_every_block_is_accounted_for():
    langs = {lang for lang, _ in blocks(README.read_text())}
    assert langs <= {"python", "rust", "sh"}, langs
    shell = [code.splitlines()[0] for lang, code in blocks(README.read_text()) if lang == "sh"]
    assert sorted(shell) == sorted(set(NOT_RUN) | SYNOPSES)


@pytest.fixture
def md_files(tmp_path):
    """The recipe's `top.pdb` and `traj.xtc`: MDAnalysisTests' adenylate kinase (a dev
    requirement; its data folder located without importing MDAnalysis)."""
    import importlib.util

    spec = importlib.util.find_spec("MDAnalysisTests")
    assert spec is not None and spec.submodule_search_locations, "MDAnalysisTests is needed"
    data = Path(spec.submodule_search_locations[0]) / "data"
    (tmp_path / "top.pdb").symlink_to(data / "adk_oplsaa.pdb")
    (tmp_path / "traj.xtc").symlink_to(data / "adk_oplsaa.xtc")
    return tmp_path


def test_python_blocks_run(md_files, monkeypatch):
    monkeypatch.chdir(md_files)
    code = [c for lang, c in blocks(README.read_text()) if lang == "python"]
    assert len(code) >= 5
    namespace: dict = {}
    checked = set()
    for k, block in enumerate(code):
        exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
        # What the blocks claim, checked on what they computed, before later blocks reuse
        # the names (the recipe rewrites traj.zarr).
        np, sm = namespace["np"], namespace["sm"]
        if "fit" in namespace and "shape" not in checked:
            checked.add("shape")
            fit = sm.align(namespace["source"], namespace["target"], scale=True)
            assert np.allclose(fit.apply(namespace["source"]), namespace["target"])
        if "backwards" in namespace and "reorder" not in checked:
            checked.add("reorder")
            found, other = namespace["found"], namespace["other"]
            assert sorted(found.permutation) == list(range(5)) and found.permutation[0] == 1
            assert float(found.alignment.rmsd) < 1e-12
            moved = found.alignment.apply(namespace["methane"])
            assert np.allclose(moved, other[found.permutation])
            rows = namespace["backwards"].permutation
            assert rows.shape == (50, 100) and np.all(rows == np.arange(100)[::-1])
        if "values" in namespace and "dask" not in checked:
            checked.add("dask")
            frames, reference = namespace["frames"], namespace["reference"]
            in_memory = sm.rmsd(frames.compute(), reference)
            assert np.array_equal(namespace["values"].compute(), in_memory)
    assert checked == {"shape", "reorder", "dask"}
    z = namespace["z"]  # the recipe's store: every CA of every frame
    assert z.shape[0] == 10 and z.shape[1:] == (214, 3)
    assert not np.any(np.asarray(z[:]) == 0)


def _options(command) -> set[str]:
    return {opt for p in command.params for opt in (*p.opts, *p.secondary_opts)}


def test_synopses_match_the_commands():
    """Every option the README's synopsis shows exists on that command."""
    shell = [c for lang, c in blocks(README.read_text()) if lang == "sh"]
    (synopsis,) = [c for c in shell if c.splitlines()[0] in SYNOPSES]
    commands = re.split(r"^(?=shapematch )", synopsis, flags=re.M)
    seen = set()
    for text in filter(None, commands):
        words = shlex.split(text.replace("[", " ").replace("]", " ").replace("|", " "))
        name = words[1]
        seen.add(name)
        opts = {w for w in words if re.match(r"--?[a-z]", w)}
        missing = opts - _options(cli.commands[name])
        assert not missing, f"{name}: {missing}"
    assert seen >= {"demo", "align", "rmsd"}


def test_rust_block_is_the_crate_doc_example():
    """The README's Rust block, character for character, is the first example of the crate
    documentation, which `cargo test` compiles and runs as a doctest."""
    rust = [c for lang, c in blocks(README.read_text()) if lang == "rust"]
    doc = "\n".join(
        line[4:] if line.startswith("//! ") else line[3:]
        for line in LIB_RS.read_text().splitlines()
        if line.startswith("//!")
    )
    (example,) = blocks(doc)[:1]
    assert rust == [example[1]]


def test_blocks_not_run_are_real_make_targets():
    """Every line of the shell blocks that are not run is a target of the Makefile."""
    makefile = (ROOT / "Makefile").read_text()
    shell = [c for lang, c in blocks(README.read_text()) if lang == "sh"]
    lines = [line for c in shell if c.splitlines()[0] in NOT_RUN for line in c.splitlines()]
    assert lines
    for line in lines:
        make, target = line.split()[:2]
        assert make == "make" and re.search(rf"^{target}:", makefile, flags=re.M), line
