"""Sphinx configuration of the shapematch site (``make docs``: ``docs/_build/html``).

Everything is local: the theme's assets, MathJax from Debian's ``libjs-mathjax`` (copied into
the site), no intersphinx fetch. The API reference is generated at build time from each
public module's ``__all__`` (``api/*.rst``), the command-line reference from the click
commands (sphinx-click), the gallery from ``examples/`` (sphinx-gallery, run at build).
"""

from __future__ import annotations

import importlib
import os
import shutil
import sys
from pathlib import Path

import shapematch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "examples"))

project = "shapematch"
author = "the shapematch developers"
copyright = "2026, the shapematch developers"
release = version = shapematch.__version__

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx_click",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
# The gallery's settings hold functions, which Sphinx cannot cache between builds: it then
# rereads every page, which is all this warning says.
suppress_warnings = ["config.cache"]

#: The public modules whose ``__all__`` the API reference documents, with their titles.
API_MODULES = {
    "shapematch": "The NumPy API",
    "shapematch.sim": "Deformable bodies (shapematch.sim)",
    "shapematch.md": "Trajectories through MDAnalysis (shapematch.md)",
    "shapematch.dask": "Bigger than memory (shapematch.dask)",
    "shapematch.torch": "Differentiable, in PyTorch (shapematch.torch)",
    "shapematch.io": "Point files (shapematch.io)",
    "shapematch.plot": "Figures (shapematch.plot)",
}


def write_api_pages() -> None:
    """``api/<module>.rst`` for each of :data:`API_MODULES`: one autosummary of its
    ``__all__``, so that a new public name gets its page with no edit here."""
    out = HERE / "api"
    out.mkdir(exist_ok=True)
    for module, title in API_MODULES.items():
        names = importlib.import_module(module).__all__
        public = [n for n in names if not n.startswith("_")]
        lines = [
            title,
            "=" * len(title),
            "",
            f".. currentmodule:: {module}",
            "",
            f".. automodule:: {module}",
            "   :no-members:",
            "",
            ".. autosummary::",
            "   :toctree: generated",
            "",
            *(f"   {n}" for n in public),
            "",
        ]
        (out / f"{module.replace('.', '_')}.rst").write_text("\n".join(lines))


write_api_pages()

autosummary_generate = True
autodoc_default_options = {"members": False}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# The checks of every public docstring: its parameters documented and their types, its
# returns, a one-line summary, an example.
numpydoc_validation_checks: set[str] = set()  # checked by tests/test_docstrings.py

#: Where the gallery's examples write their pictures (each takes the path as its argument).
GALLERY_OUT = HERE / "_build" / "gallery_pictures"


def _picture_of(script: str) -> Path:
    return GALLERY_OUT / (Path(script).stem + ".png")


def _example_argv(gallery_conf, script_vars) -> list[str]:
    """Each example's command line: where to write its picture (decompose_batch draws none
    and prints its table, which the gallery shows)."""
    GALLERY_OUT.mkdir(parents=True, exist_ok=True)
    picture = _picture_of(script_vars["src_file"])
    picture.unlink(missing_ok=True)
    return [str(picture)]


def _written_picture(block, block_vars, gallery_conf) -> str:
    """The picture the example wrote (the examples save and close their figures, so
    matplotlib's own scraper finds none), as the gallery's image of the example."""
    from sphinx_gallery.scrapers import figure_rst

    picture = _picture_of(block_vars["src_file"])
    if not picture.exists():
        return ""
    target = Path(next(block_vars["image_path_iterator"]))
    shutil.move(picture, target)
    return figure_rst([str(target)], gallery_conf["src_dir"])


sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "gallery",
    # Every example runs at build time.
    "filename_pattern": r".*",
    "reset_argv": _example_argv,
    "image_scrapers": (_written_picture,),
    "download_all_examples": False,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "plot_gallery": "True",
    # Its timing pages load jQuery and DataTables from CDNs: the site stays local.
    "write_computation_times": False,
}

html_theme = "pydata_sphinx_theme"
html_title = "shapematch"
html_theme_options = {
    "navigation_with_keys": False,
    "show_prev_next": False,
    "footer_start": ["copyright"],
    "footer_end": [],
}
# The theme reads the colour mode from here; unset, its script logs an error on a first visit.
html_context = {"default_mode": "auto"}
html_static_path = ["_static"]
# Two triangles, one turned onto the other (browsers ask for an icon: without one, a 404).
html_favicon = "_static/favicon.svg"

# MathJax from Debian's libjs-mathjax, copied into the site: no CDN.
MATHJAX = Path(os.environ.get("SHAPEMATCH_MATHJAX", "/usr/share/javascript/mathjax"))
mathjax_path = "mathjax/MathJax.js?config=TeX-AMS_CHTML"
# MathJax 2 (Debian's) typesets only what this names: Sphinx's \(...\) and \[...\] in its
# "math" elements (the theme marks the whole page "document", which MathJax must not scan).
mathjax2_config = {
    "tex2jax": {
        "inlineMath": [["\\(", "\\)"]],
        "displayMath": [["\\[", "\\]"]],
        "processEscapes": True,
        "ignoreClass": "document",
        "processClass": "math|output_area",
    }
}


def _copy_mathjax(app, exception) -> None:
    if exception is not None or app.builder.name != "html":
        return
    if not (MATHJAX / "MathJax.js").exists():
        raise RuntimeError(
            f"MathJax not found at {MATHJAX} (install Debian's libjs-mathjax: make docs-deps)"
        )
    dest = Path(app.outdir) / "_static" / "mathjax"
    if not dest.exists():
        # The TeX input and CommonHTML output the config names (with its TeX fonts); not the
        # unpacked sources, the SVG and HTML-CSS outputs, other fonts and the tests (50 MB).
        skip = shutil.ignore_patterns("unpacked", "test", "SVG", "HTML-CSS", "STIX-Web")
        shutil.copytree(MATHJAX, dest, ignore=skip)
        fonts = MATHJAX / "fonts" / "HTML-CSS" / "TeX"
        shutil.copytree(fonts, dest / "fonts" / "HTML-CSS" / "TeX")


def setup(app) -> None:
    app.connect("build-finished", _copy_mathjax)
