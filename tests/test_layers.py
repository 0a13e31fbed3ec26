"""The import graph reads top-down: checked on the sources (ast), so no module needs importing."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at any depth (function-level imports included), absolute names."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return names


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports_of(path: Path, package: str) -> set[str]:
    return {name for name in imported_modules(path) if name == package or name.startswith(package + ".")}


def test_the_decoder_does_not_import_the_encoder():
    assert not _imports_of(ROOT / "codec" / "decoder.py", "codec.encoder")


def test_the_product_never_imports_tools():
    offenders = {module_name(p): sorted(_imports_of(p, "tools")) for pkg in ("codec", "bitstream")
                 for p in sources(pkg) if _imports_of(p, "tools")}
    assert not offenders


def test_bitstream_imports_nothing_from_codec():
    offenders = {module_name(p): sorted(_imports_of(p, "codec")) for p in sources("bitstream")
                 if _imports_of(p, "codec")}
    assert not offenders


def test_the_checks_see_function_level_imports():
    """The walk must catch an import hidden in a function, as `sadm bench` once imported tools/."""
    module = ROOT / "codec" / "cli.py"
    assert "codec.codec_cli" in imported_modules(module)  # imported inside a function there
