"""The `all` extra installs every other extra, so `pip install 'shapematch[all]'` gives
everything the README and the guides mention, also after later extras are added."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+; the package itself needs 3.9

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def _extras() -> dict[str, list[str]]:
    with PYPROJECT.open("rb") as f:
        return tomllib.load(f)["project"]["optional-dependencies"]


def _covered(requirements: list[str]) -> set[str]:
    """The extras named by ``shapematch[a,b]`` requirements of `all`."""
    names: set[str] = set()
    for req in requirements:
        m = re.fullmatch(r"\s*shapematch\s*\[([^\]]*)\]\s*", req)
        assert m, f"`all` should name the other extras as shapematch[...], got {req!r}"
        names.update(x.strip() for x in m.group(1).split(","))
    return names


def test_all_covers_every_extra():
    extras = _extras()
    others = set(extras) - {"all"}
    covered = _covered(extras["all"])
    assert covered == others, (
        f"missing from `all`: {sorted(others - covered)}; unknown: {sorted(covered - others)}"
    )


def test_scipy_is_in_an_extra():
    """`sm.anisotropy` and `sm.reorder` need scipy."""
    extras = _extras()
    assert any(
        re.match(r"scipy\b", r) for name, reqs in extras.items() if name != "all" for r in reqs
    )
