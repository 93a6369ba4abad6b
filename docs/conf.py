"""Sphinx configuration of epmflow's site: the API reference from the numpydoc docstrings,
the docs/*.md pages (MyST) and the executed examples gallery (sphinx-gallery).

Build (from the repository root, warnings are errors)::

    .venv/bin/sphinx-build -W --keep-going -b html docs docs/_build/html

Why Sphinx (and not MkDocs + mkdocstrings): the docstrings are numpydoc, which numpydoc
renders natively (Parameters / Returns tables, array shapes); the pages are Markdown, which
MyST reads as they are; sphinx-gallery executes the examples and renders their figures and
printed numbers, as the field's packages (py-pde, Dedalus, HOOMD-blue) do; and ``-W`` turns
a broken cross-reference into a failed build.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("MPLBACKEND", "Agg")

import epmflow  # noqa: E402

project = "epmflow"
author = "epmflow developers"
copyright = "epmflow developers"  # noqa: A001
release = version = epmflow.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "notes", "gallery/*.ipynb", "gallery/*.py",
                    "gallery/*.json", "gallery/*.zip", "gallery/*.md5"]

# -- API reference ---------------------------------------------------------------------------
templates_path = ["_templates"]
autosummary_generate = True
autosummary_imported_members = False  # (a package's re-exports are documented where defined)
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # the numpydoc sections say the types
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# -- pages -------------------------------------------------------------------------------------
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
suppress_warnings = ["myst.header"]  # (pages that start below level 1 headings)

# -- gallery -----------------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples" / "gallery"),
    "gallery_dirs": "gallery",
    "filename_pattern": r"/plot_",  # every script is executed
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
}

html_theme = "alabaster"
html_title = f"epmflow {release}"
html_theme_options = {"description": "Elastoplastic lattice model of soft amorphous solids "
                                     "(Nicolas & Barrat, Soft Matter 2013)",
                      "fixed_sidebar": True}
html_static_path: list[str] = []
