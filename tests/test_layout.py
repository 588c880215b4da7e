"""The layout shows the architecture: layers that import only downwards, small modules, a lean contract.

- every ``gossamer`` import (lazy ones inside functions included) goes from a
  layer to the same or a lower one: core and io (1) < solve (2) < drivers (3)
  < apps (4); the public API (``__init__``, ``testing``) and the plugins may
  use every layer below apps, and the plugins never the drivers or apps;
- at most 8 modules directly in framework/, none over 650 lines in
  framework/ or plugins/;
- docs/engine.md's layout block names exactly the modules there are;
- ``ForceTerm`` has at most 13 public members (the matrix-free ones are on
  ``MatrixFreeTerm``);
- no benchmark scene names and no dates in framework/ or plugins/.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"gossamer": ROOT / "framework", "gossamer_plugins": ROOT / "plugins"}
LAYERS = {"core": 1, "io": 1, "solve": 2, "drivers": 3, "apps": 4}
TOP = 5  # gossamer/__init__.py and gossamer/testing.py


def modules() -> dict[str, Path]:
    out = {}
    for package, root in PACKAGES.items():
        for path in sorted(root.rglob("*.py")):
            if "examples" in path.parts:
                continue
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


MODULES = modules()


def layer(module: str) -> int:
    parts = module.split(".")
    if parts[0] == "gossamer_plugins":
        return TOP
    if len(parts) == 1 or parts[1] == "testing":
        return TOP
    return LAYERS[parts[1]]


def imported(module: str, path: Path) -> set[str]:
    """Every gossamer/gossamer_plugins module ``path`` imports, anywhere in the file."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in MODULES)
    return {name for name in out if name and name.split(".")[0] in PACKAGES}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_run_down_the_layers(module):
    here = layer(module)
    for target in imported(module, MODULES[module]):
        if target in ("gossamer", "gossamer_plugins"):
            continue  # the public API, imported by the plugins
        if module.startswith("gossamer_plugins"):
            assert target.startswith("gossamer_plugins") or layer(target) <= LAYERS["solve"], \
                f"{module} imports {target}: plugins use the core and the public API only"
            continue
        assert target.split(".")[0] == "gossamer", f"{module} imports the plugins ({target})"
        assert layer(target) <= here, f"{module} (layer {here}) imports {target} (layer {layer(target)})"


def test_modules_are_few_at_the_top_and_small_everywhere():
    top = [p for p in (ROOT / "framework").glob("*.py")]
    assert len(top) <= 8, sorted(p.name for p in top)
    long = {str(p.relative_to(ROOT)): n for p in MODULES.values() if (n := len(p.read_text().splitlines())) > 650}
    assert not long


def test_the_engine_page_lists_every_module():
    page = (ROOT / "docs" / "engine.md").read_text()
    section = page[page.index("## Layout of the code"):]
    block = section[section.index("```\n") + 4:]
    block = block[:block.index("```")]
    listed, stack = set(), []
    for line in block.splitlines():
        indent = (len(line) - len(line.lstrip())) // 2
        word = line.split()[0]
        stack[indent:] = [word.rstrip("/")]
        if word.endswith(".py"):
            listed.add("/".join(stack))
    actual = {str(p.relative_to(ROOT)) for p in MODULES.values() if p.name != "__init__.py"}
    actual |= {"framework/__init__.py"}
    assert listed == actual, (sorted(actual - listed), sorted(listed - actual))


def test_the_force_term_contract_is_lean():
    from gossamer import ForceTerm, MatrixFreeTerm

    public = {name for name in dir(ForceTerm) if not name.startswith("_")}
    assert len(public) <= 13, sorted(public)
    for name in ("jacobian_action", "lean_dropped", "ring_rows", "method_note", "block_has_jacobian",
                 "action_symmetric", "has_action"):
        assert name not in public and hasattr(MatrixFreeTerm, name), name


SCENE_NAMES = re.compile(r"\bS(1|2t|2u|8t|8u|32u|100u|100ul)\b|\bn(12|16|32|64)u\b|20[0-9]{2}-[01][0-9]-[0-3][0-9]")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_code_names_no_benchmark_scene_or_date(module):
    hits = [f"{i}: {line.strip()}" for i, line in enumerate(MODULES[module].read_text().splitlines(), 1)
            if SCENE_NAMES.search(line)]
    assert not hits, hits
