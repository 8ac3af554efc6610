"""Every public docstring passes numpydoc's checks PR01 (every parameter documented), PR02
(no unknown one), RT01 and RT02 (a Returns section, with types), SS01 (a one-line summary)
and EX01 (an example): the docstrings are the API reference of the site, and its examples run
under ``--doctest-modules``. A result class (a NamedTuple or dataclass) documents its fields
under ``Attributes``, which stand for its constructor's parameters here. Without
numpydoc these tests skip, except under CI (``SHAPEMATCH_CI=1``), which runs them after
`make site` has installed it."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import os

import pytest
from site_modules import API_MODULES

try:
    import numpydoc.validate as numpydoc
    from numpydoc.docscrape import ClassDoc
except ImportError:  # requirements-docs.txt, which `make site` installs
    if os.environ.get("SHAPEMATCH_CI") == "1":
        raise
    pytest.skip("numpydoc is not installed: run `make site`", allow_module_level=True)

CHECKS = {"PR01", "PR02", "RT01", "RT02", "SS01", "EX01"}


def documented() -> list[str]:
    """Every public function and class of :data:`API_MODULES` (constants take their type's
    docstring, which is not theirs to check)."""
    names = []
    for module in API_MODULES:
        mod = importlib.import_module(module)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if not name.startswith("_") and (inspect.isclass(obj) or callable(obj)):
                names.append(f"{module}.{name}")
    return names


def failed_checks(name: str) -> set[str]:
    result = numpydoc.validate(name)
    failed = {code for code, _ in result["errors"] if code in CHECKS}
    module, attr = name.rsplit(".", 1)
    obj = getattr(importlib.import_module(module), attr)
    fields = getattr(obj, "_fields", None)  # a NamedTuple's
    if dataclasses.is_dataclass(obj):
        fields = [f.name for f in dataclasses.fields(obj)]
    if "PR01" in failed and inspect.isclass(obj) and fields is not None:
        # "a, b : type" documents both.
        attributes = {n.strip() for a in ClassDoc(obj)["Attributes"] for n in a.name.split(",")}
        if set(fields) <= attributes:
            failed.discard("PR01")
    return failed


@pytest.mark.parametrize("name", documented())
def test_public_docstring(name):
    assert failed_checks(name) == set()
