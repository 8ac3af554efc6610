"""Every picture in docs/ is current: `make docs` (scripts/make_docs.py) writes each
picture together with the arrays it draws (docs/NAME.npz); this recomputes those arrays
from the code as it is now and fails when they differ, i.e. when the picture is stale."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

_spec = importlib.util.spec_from_file_location("make_docs", ROOT / "scripts" / "make_docs.py")
assert _spec is not None and _spec.loader is not None
make_docs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_docs)


def test_every_picture_is_made_by_make_docs():
    pictures = {p.stem for p in DOCS.glob("*.png")}
    assert pictures == set(make_docs.PICTURES)
    shown = re.findall(r"!\[[^\]]*\]\(docs/([^)]+)\.png\)", (ROOT / "README.md").read_text())
    assert shown and set(shown) <= set(make_docs.PICTURES)
    assert "docs:" in (ROOT / "Makefile").read_text()


@pytest.mark.parametrize("name", sorted(make_docs.PICTURES))
def test_picture_is_current(name):
    stored = np.load(DOCS / f"{name}.npz")
    compute, _ = make_docs.PICTURES[name]
    now = compute()
    assert set(now) == set(stored.files), f"run `make docs`: docs/{name}.png draws other data"
    for key, value in now.items():
        old = stored[key]
        assert old.shape == np.shape(value), f"docs/{name}.png is stale ({key}): run `make docs`"
        scale = max(float(np.abs(old).max(initial=0)), 1.0)
        assert np.allclose(value, old, rtol=1e-6, atol=1e-6 * scale), (
            f"docs/{name}.png is stale ({key} differs): run `make docs`"
        )
