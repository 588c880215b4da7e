"""The documentation still works: runnable blocks run, excerpts match, links and names resolve.

Conventions (stated for writers in docs/index.md):

- a fenced block whose info string is ``sh runnable`` (or ``bash runnable``)
  is run by bash (``-e -o pipefail``) from the project root with the
  virtual environment's bin first on PATH; it must succeed;
- ``python runnable`` blocks are run the same way with the project's Python;
- ``<lang> file=PATH`` blocks must be verbatim excerpts of PATH (relative to
  the project root), so code shown in the docs cannot drift from the code;
- every relative link (and ``#anchor``) resolves; every page of docs/ is
  listed in docs/index.md; every ``gossamer.x.y`` / ``gossamer_plugins.x.y``
  name quoted in backticks exists.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted([ROOT / "README.md", *ROOT.glob("docs/**/*.md")])
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<info>[^`\n]*)\n(?P<body>.*?)^(?P=indent)```[ \t]*$",
                   re.MULTILINE | re.DOTALL)
# Pages expected to hold runnable shell commands (the test must not pass by finding none).
MUST_RUN = {"docs/quickstart.md", "docs/petsc.md", "docs/writing-plugins.md"}


@dataclass
class Block:
    page: Path
    line: int
    lang: str
    flags: set
    attrs: dict
    text: str

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks() -> list[Block]:
    out = []
    for page in PAGES:
        source = page.read_text()
        for match in FENCE.finditer(source):
            words = match["info"].split()
            lang = words[0] if words else ""
            flags = {w for w in words[1:] if "=" not in w}
            attrs = dict(w.split("=", 1) for w in words[1:] if "=" in w)
            indent = len(match["indent"])
            text = "".join(line[indent:] if line[:indent].strip() == "" else line
                           for line in match["body"].splitlines(keepends=True))
            out.append(Block(page, source.count("\n", 0, match.start()) + 1, lang, flags, attrs, text))
    return out


BLOCKS = blocks()
RUNNABLE = [b for b in BLOCKS if "runnable" in b.flags]
EXCERPTS = [b for b in BLOCKS if "file" in b.attrs]


def environment():
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.pop("PYTHONPATH", None)
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    env.setdefault("PYVISTA_OFF_SCREEN", "true")
    return env


def test_the_runnable_convention_is_in_use():
    pages = {str(b.page.relative_to(ROOT)) for b in RUNNABLE if b.lang in ("sh", "bash")}
    assert MUST_RUN <= pages, f"no runnable shell block in {sorted(MUST_RUN - pages)}"
    for b in RUNNABLE:
        assert b.lang in ("sh", "bash", "python"), f"{b.id}: runnable blocks are sh, bash or python"


@pytest.mark.parametrize("block", RUNNABLE, ids=[b.id for b in RUNNABLE])
def test_runnable_block_runs(block):
    if block.lang == "python":
        command = [sys.executable, "-c", block.text]
    else:
        command = ["bash", "-e", "-o", "pipefail", "-c", block.text]
    # A block is a few cheap commands (seconds); the limit only stops a hung one.
    result = subprocess.run(command, cwd=ROOT, env=environment(), capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, (f"{block.id} failed ({result.returncode}):\n{block.text}\n"
                                    f"--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-3000:]}")


@pytest.mark.parametrize("block", EXCERPTS, ids=[b.id for b in EXCERPTS])
def test_excerpt_is_verbatim_from_its_file(block):
    path = ROOT / block.attrs["file"]
    assert path.is_file(), f"{block.id}: {block.attrs['file']} does not exist"
    assert block.text.strip("\n") in path.read_text(), \
        f"{block.id}: the excerpt is no longer in {block.attrs['file']}; copy it again"


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set:
    text = FENCE.sub("", page.read_text())
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", text, re.MULTILINE)}


def links(page: Path):
    text = FENCE.sub("", page.read_text())
    text = re.sub(r"`[^`\n]*`", "", text)                 # inline code is not a link
    for match in re.finditer(r"\[[^\]]*\]\(([^)\s]+)\)", text):
        yield match.group(1)


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_and_anchors_resolve(page):
    broken = []
    for target in links(page):
        if re.match(r"[a-z]+:", target):                   # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(f"{target}: no such file")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{target}: no heading with anchor #{anchor}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_index_lists_every_page():
    index = ROOT / "docs" / "index.md"
    listed = {(index.parent / t.partition("#")[0]).resolve() for t in links(index)}
    pages = [p for p in (ROOT / "docs").glob("*.md")
             if p != index and len(p.read_text().strip().splitlines()) > 1]   # one line: a pointer
    missing = sorted(p.name for p in pages if p.resolve() not in listed)
    assert not missing, f"docs/index.md does not list {missing}"


def resolve(name: str):
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(name)


def test_names_quoted_in_the_docs_exist():
    names = {(page, m.group(1)) for page in PAGES
             for m in re.finditer(r"`((?:gossamer|gossamer_plugins)(?:\.[A-Za-z_]\w*)+)", page.read_text())}
    assert len(names) > 10            # theory.md alone maps a dozen functions
    missing = []
    for page, name in sorted(names):
        try:
            resolve(name)
        except (ImportError, AttributeError):
            missing.append(f"{page.relative_to(ROOT)}: {name}")
    assert not missing, "names in the docs that do not exist: " + ", ".join(missing)
