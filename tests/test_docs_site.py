"""The documentation site builds with Sphinx, warnings as errors: the Markdown pages of docs/ and the
Python API reference generated from the docstrings (docs/api.md), so a renamed function, a docstring
that does not parse or a page left out of the site cannot land.

    .venv/bin/python -m sphinx -W -b html docs docs/_build/html
"""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx")
pytest.importorskip("myst_parser")
pytest.importorskip("numpydoc")

DOCS = Path(__file__).resolve().parent.parent / "docs"


@pytest.mark.slow
def test_the_site_builds_without_warnings_and_holds_the_api(tmp_path):
    done = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS),
                           str(tmp_path / "html")], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    api = (tmp_path / "html" / "api.html").read_text()
    for name in ("gossamer.run", "gossamer.load", "gossamer.sweep", "gossamer.ForceTerm", "jacobian_action",
                 "gossamer_register_forces", "check_term"):
        assert name in api, name
    assert (tmp_path / "html" / "writing-plugins.html").exists() and (tmp_path / "html" / "python.html").exists()
