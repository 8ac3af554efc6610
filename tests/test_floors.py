"""The core's floors (ARCHITECTURE.md): a module of `crates/shapematch/src` uses only modules
on floors below its own (the ground floor's among themselves without a circle), so no room
reaches into one above it and the import graph has no circle."""

import re
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "crates" / "shapematch" / "src"

# Floor of each top-level module of the core; lib.rs, the crate's face, is above them all.
FLOORS = {
    "error": 0,
    "lane": 0,
    "simd": 0,
    "transpose": 0,
    "threads": 0,
    "alloc": 0,
    "mat": 1,
    "voxels": 1,
    "decomp": 2,
    "align": 3,
    "pairwise": 4,
    "icp": 4,
    "sim": 4,
    "grad": 4,
}


def _module_of(path: Path) -> str:
    return path.relative_to(SRC).parts[0].removesuffix(".rs")


def _uses(text: str) -> set[str]:
    """Top-level modules named by `crate::…` paths, including `use crate::{a, b::c}`."""
    text = re.sub(r"//[^\n]*", "", text)  # comments and docs name modules without using them
    found = set(re.findall(r"\bcrate::(\w+)", text))
    for group in re.findall(r"\bcrate::\{([^}]*)\}", text):
        found |= {m.group(1) for m in re.finditer(r"(?:^|,)\s*(\w+)", group)}
    return found


def _reexports() -> dict[str, str]:
    """Names the crate's face re-exports (`crate::Error`), each to the module that holds it."""
    out = {}
    face = (SRC / "lib.rs").read_text()
    for module, names in re.findall(r"pub use (\w+)::\{?([^};]*)\}?;", face):
        out |= {name.strip(): module for name in names.split(",") if name.strip()}
    return out


def graph() -> dict[str, set[str]]:
    names = _reexports()
    edges: dict[str, set[str]] = {m: set() for m in FLOORS}
    for path in SRC.rglob("*.rs"):
        if path.name == "lib.rs":
            continue
        module = _module_of(path)
        edges[module] |= {names.get(m, m) for m in _uses(path.read_text())} - {module}
    return edges


def test_every_module_has_a_floor():
    on_disk = {_module_of(p) for p in SRC.rglob("*.rs") if p.name != "lib.rs"}
    assert on_disk == set(FLOORS)


@pytest.mark.parametrize("module", sorted(FLOORS))
def test_a_module_uses_only_the_floors_below_it(module):
    above = {
        m
        for m in graph()[module]
        if FLOORS[m] > FLOORS[module] or (FLOORS[m] == FLOORS[module] and FLOORS[m] > 0)
    }
    assert not above, f"{module} (floor {FLOORS[module]}) uses {sorted(above)}"


def test_the_import_graph_has_no_circle():
    try:
        tuple(TopologicalSorter(graph()).static_order())
    except CycleError as e:  # pragma: no cover - the failure's message
        pytest.fail(f"import circle: {e.args[1]}")


PACKAGE = Path(__file__).resolve().parents[1] / "python" / "shapematch"


def test_no_python_module_imports_another_modules_private_names():
    # A private name stays in its module: what several modules share is a public name of a
    # private module (_validate's checks, _text.one_line). A package may import its own
    # private submodules, and anything may import the core binding.
    import ast

    leaks = []
    for path in PACKAGE.rglob("*.py"):
        package = ".".join(("shapematch", *path.relative_to(PACKAGE).parent.parts))
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or not (node.module or "").startswith(
                "shapematch"
            ):
                continue
            for alias in node.names:
                own_submodule = node.module == package and (PACKAGE.parent / Path(
                    *package.split("."), alias.name)).with_suffix(".py").exists()  # fmt: skip
                core = node.module == "shapematch._core" or (
                    node.module == "shapematch" and alias.name == "_core"
                )
                dunder = alias.name.startswith("__")
                if alias.name.startswith("_") and not (own_submodule or core or dunder):
                    leaks.append(f"{path.relative_to(PACKAGE)}: {node.module}.{alias.name}")
    assert not leaks
