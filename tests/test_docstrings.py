"""Every public docstring passes numpydoc's checks PR01 (every parameter documented), PR02
(no unknown one), RT01 and RT02 (a Returns section, with types), SS01 (a one-line summary)
and EX01 (an example): the docstrings are the API reference of the site, and its examples run
under ``--doctest-modules``. A result class (a NamedTuple or dataclass) documents its fields
under ``Attributes``, which stand for its constructor's parameters here.

The names of :data:`BACKLOG` do not pass yet; each must still fail exactly its listed checks,
so that a fixed docstring leaves the list and a new public name cannot join it. Without
numpydoc these tests skip, except under CI (``SHAPEMATCH_CI=1``), which runs them after
`make site` has installed it."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import os

import pytest

try:
    import numpydoc.validate as numpydoc
    from numpydoc.docscrape import ClassDoc
except ImportError:  # requirements-docs.txt, which `make site` installs
    if os.environ.get("SHAPEMATCH_CI") == "1":
        raise
    pytest.skip("numpydoc is not installed: run `make site`", allow_module_level=True)

CHECKS = {"PR01", "PR02", "RT01", "RT02", "SS01", "EX01"}
#: The public modules the site's API reference documents (docs/conf.py's API_MODULES).
MODULES = (
    "shapematch",
    "shapematch.sim",
    "shapematch.md",
    "shapematch.dask",
    "shapematch.io",
    "shapematch.plot",
)
#: Docstrings still to complete, with the checks each fails today.
BACKLOG = {
    "shapematch.md.Block": {"EX01", "PR01"},
    "shapematch.md.MovedChunk": {"EX01", "PR01"},
    "shapematch.md.Stamp": {"EX01", "PR01"},
    "shapematch.md.check_finite": {"EX01", "PR01"},
    "shapematch.md.chunk_size": {"EX01", "PR01", "RT01"},
    "shapematch.md.frame_in_file": {"EX01", "PR01", "RT01"},
    "shapematch.md.frame_positions": {"EX01", "PR01", "RT01"},
    "shapematch.md.has_coordinates": {"EX01", "PR01", "RT01"},
    "shapematch.md.load": {"EX01", "PR01", "RT01"},
    "shapematch.md.make_whole": {"EX01", "PR01"},
    "shapematch.md.masses": {"EX01", "PR01", "RT01"},
    "shapematch.md.quiet": {"EX01"},
    "shapematch.md.read_chunks": {"EX01", "PR01"},
    "shapematch.md.rmsd_trace": {"EX01", "PR01", "RT01"},
    "shapematch.md.rmsf": {"EX01", "PR01", "RT01"},
    "shapematch.md.select": {"EX01", "PR01", "RT01"},
    "shapematch.md.selection": {"EX01", "PR01", "RT01"},
    "shapematch.md.superposed_chunks": {"EX01", "PR01"},
    "shapematch.md.write_frames": {"EX01", "PR01"},
}


def documented() -> list[str]:
    """Every public function and class of :data:`MODULES` (constants take their type's
    docstring, which is not theirs to check)."""
    names = []
    for module in MODULES:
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
        attributes = {a.name for a in ClassDoc(obj)["Attributes"]}
        if set(fields) <= attributes:
            failed.discard("PR01")
    return failed


@pytest.mark.parametrize("name", documented())
def test_public_docstring(name):
    assert failed_checks(name) == BACKLOG.get(name, set())


def test_the_backlog_names_public_objects():
    assert set(BACKLOG) <= set(documented())
