"""The public modules the site's API reference documents: docs/conf.py's ``API_MODULES``,
read from the file without running it (importing it writes the API pages), so that the site
and docstring tests check the very list the site is built from."""

from __future__ import annotations

import ast
from pathlib import Path

CONF = Path(__file__).resolve().parents[1] / "docs" / "conf.py"


def _api_modules() -> tuple[str, ...]:
    for node in ast.parse(CONF.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "API_MODULES" for t in node.targets
        ):
            return tuple(ast.literal_eval(node.value))
    raise LookupError(f"{CONF} has no API_MODULES")


API_MODULES = _api_modules()
