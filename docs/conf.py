"""Sphinx configuration of the documentation site: the Markdown pages of docs/ and the Python API reference.

    .venv/bin/python -m sphinx -W -b html docs docs/_build/html

(tests/test_docs_site.py builds it, warnings as errors.)
"""

project = "Gossamer"
author = "The Gossamer developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "numpydoc"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "examples", "results", "scripts", "images"]
myst_heading_anchors = 3
# Relative links to files outside the site (the README, CHANGELOG.md, source files) are checked by
# tests/test_docs.py; Sphinx would call them missing documents.
suppress_warnings = ["myst.xref_missing"]
autodoc_member_order = "bysource"
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_validation_checks = set()
html_theme = "alabaster"
