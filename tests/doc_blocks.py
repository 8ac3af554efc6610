"""The code blocks of the README and of the site's pages, and how their shell lines are
checked: shared by tests/test_readme.py and tests/test_guides.py."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
LIB_RS = ROOT / "crates" / "shapematch" / "src" / "lib.rs"


def blocks(text: str) -> list[tuple[str, str]]:
    """(language, code) of every fenced code block, in order; MyST directives
    (```` ```{toctree} ````, ```` ```{include} ````) are not code and are left out."""
    return [
        (m.group(1), m.group(2))
        for m in re.finditer(r"^```([^\n`]*)\n(.*?)^```$", text, flags=re.M | re.S)
        if not m.group(1).startswith("{")
    ]


def crate_doc_example() -> str:
    """The first example of the crate documentation, which `cargo test` runs."""
    doc = "\n".join(
        line[4:] if line.startswith("//! ") else line[3:]
        for line in LIB_RS.read_text().splitlines()
        if line.startswith("//!")
    )
    return blocks(doc)[0][1]


def extras() -> set[str]:
    with (ROOT / "pyproject.toml").open("rb") as f:
        return set(tomllib.load(f)["project"]["optional-dependencies"])


def check_pip_line(line: str) -> None:
    """`pip install shapematch` or `pip install 'shapematch[extra]'` of an extra that exists."""
    words = shlex.split(line)
    assert words[:2] == ["pip", "install"] and len(words) == 3, line
    m = re.fullmatch(r"shapematch(?:\[(\w+)\])?", words[2])
    assert m, line
    assert m.group(1) is None or m.group(1) in extras(), f"no extra {m.group(1)!r}: {line}"


def run_command(line: str, cwd: Path) -> subprocess.CompletedProcess:
    """A `shapematch ...` line run as the reader would, in `cwd`; it must succeed."""
    words = shlex.split(line)
    assert words[0] == "shapematch", line
    done = subprocess.run(
        [sys.executable, "-m", "shapematch", *words[1:]],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, f"{line}\n{done.stderr}"
    return done


def options(command) -> set[str]:
    return {opt for p in command.params for opt in (*p.opts, *p.secondary_opts)}


def check_synopsis(synopsis: str) -> set[str]:
    """Every option a synopsis block shows exists on its command; the commands it shows."""
    from shapematch.cli import main as cli

    seen = set()
    for text in filter(None, re.split(r"^(?=shapematch )", synopsis, flags=re.M)):
        words = shlex.split(text.replace("[", " ").replace("]", " ").replace("|", " "))
        name = words[1]
        seen.add(name)
        missing = {w for w in words if re.match(r"--?[a-z]", w)} - options(cli.commands[name])
        assert not missing, f"{name}: {missing}"
    return seen
