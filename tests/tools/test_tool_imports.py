"""Every name a tool imports, at the top or inside a function, exists where it imports it from.

Why: tools import most of the codec inside ``main`` (so ``--help`` is fast), and a benchmark runs
only when its record is rerun; a name removed from the codec broke ``tools.refresh_bench`` for a
session without a test noticing (`codec.motion.clip.estimate_clip`, session 12). This reads each
tool's source and checks each ``from X import Y`` of the project's packages, without running it.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("codec", "bitstream", "tools")
TOOLS = sorted(p for p in (ROOT / "tools").glob("*.py") if p.name != "__init__.py")


def _imports(path: Path) -> list[tuple[str, str, int]]:
    """(module, name, line) of every ``from module import name`` of the project's packages."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if (isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                and node.module.split(".")[0] in PACKAGES):
            out.extend((node.module, alias.name, node.lineno) for alias in node.names)
    return out


@pytest.mark.parametrize("path", TOOLS, ids=lambda p: p.stem)
def test_every_name_a_tool_imports_exists(path):
    missing = []
    for module, name, line in _imports(path):
        target = importlib.import_module(module)
        if not hasattr(target, name):
            try:
                importlib.import_module(f"{module}.{name}")  # a submodule
            except ImportError:
                missing.append(f"{path.name}:{line}: from {module} import {name}")
    assert not missing, missing


def test_the_check_sees_a_name_that_is_gone(tmp_path):
    """The check itself: a tool importing a name its module lacks is caught."""
    tool = tmp_path / "broken.py"
    tool.write_text("def main():\n    from codec.motion.clip import no_such_function\n")
    ((module, name, _),) = _imports(tool)
    assert not hasattr(importlib.import_module(module), name)
