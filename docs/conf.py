"""Sphinx configuration of the optistrain documentation site (build: ``bash scripts/docs.sh``).

Prose pages are Markdown (MyST), so the files the repository already keeps in Markdown
(docs/results_file.md, bench/README.md, bench/results/*.md) are included, not copied. The API
reference is generated from the numpy-style docstrings of the installed package (numpydoc).
"""

from __future__ import annotations

import sys
from pathlib import Path

import optistrain

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))

project = "optistrain"
author = "the optistrain authors"
copyright = "optistrain authors, BSD-3-Clause"
release = optistrain.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "settings_table",
    "bench_pages",
]

smartquotes = False  # option values such as 'none' are literal: keep straight quotes
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

# The API page documents the public names of `optistrain` itself, so it does not depend on which
# internal module defines them. numpydoc renders Parameters/Returns; class members are listed by
# autodoc (numpydoc's own member tables would need a stub page per member).
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # the docstrings state types with their units
autosummary_generate = False
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "pydata_sphinx_theme"
html_title = f"optistrain {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version", "theme-version"],
}
# No left sidebar on pages without sub-pages (it would be empty); the benchmarks page lists its results.
html_sidebars = {"**": [], "benchmarks": ["sidebar-nav-bs"]}
html_static_path: list[str] = []
html_last_updated_fmt = None
