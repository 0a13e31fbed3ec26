"""The import graph reads top-down: checked on the sources (ast), so no module needs importing."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def import_targets(path: Path) -> list[tuple[str, str | None]]:
    """(module, name) per import in ``path`` at any depth (function-level and TYPE_CHECKING imports
    included), module names absolute; ``name`` is what a ``from module import name`` takes (None
    for ``import module``), which may itself be a module."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found: list[tuple[str, str | None]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            found += [(module, alias.name) for alias in node.names]
    return found


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, and for ``from pkg import name`` also ``pkg.name`` (it may be a module)."""
    names: set[str] = set()
    for module, name in import_targets(path):
        names.add(module)
        if name is not None:
            names.add(f"{module}.{name}")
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


#: The core modules every layer of codec may use (the errors users see, progress bars, video and
#: atomic file I/O); each imports no other codec module but these.
SHARED = frozenset({"codec.errors", "codec.progress", "codec.video"})


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_the_shared_modules_import_no_other_codec_module():
    graph = import_graph(("codec",))
    offenders = {name: sorted(graph[name] - SHARED) for name in SHARED if graph[name] - SHARED}
    assert not offenders


def test_the_face_model_imports_nothing_above_it():
    """codec.model (landmarks, shape, texture, SADM, FaceModel, its files) is the lowest layer: no
    import of the codec core (encoder, decoder, wire, ...), codec.live, codec.bench or codec.cli."""
    graph = import_graph(("codec",))
    offenders = {name: sorted(t for t in targets if not _within(t, "codec.model") and t not in SHARED)
                 for name, targets in graph.items() if _within(name, "codec.model")}
    assert {name for name, bad in offenders.items() if bad} == set(), offenders
    assert "codec.model.face_model" in graph  # the walk saw the package


def test_only_the_command_line_imports_the_command_line():
    """codec.cli sits on top: no module of codec outside it (core, model, live, bench) imports it."""
    graph = import_graph(("codec",))
    offenders = {name: sorted(t for t in targets if _within(t, "codec.cli"))
                 for name, targets in graph.items() if not _within(name, "codec.cli")}
    assert {name for name, bad in offenders.items() if bad} == set(), offenders
    assert "codec.cli.main" in graph and graph["codec.cli.main"] & {"codec.cli.coding", "codec.cli.stream"}


def test_the_checks_see_function_level_imports():
    """The walk must catch an import hidden in a function, as `sadm bench` once imported tools/."""
    module = ROOT / "codec" / "cli" / "main.py"
    assert "codec.cli.coding" in imported_modules(module)  # imported inside a function there


def import_graph(packages: tuple[str, ...] = ("codec", "bitstream"),
                 exclude: tuple[str, ...] = ()) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports (``from pkg import name`` counts as pkg.name
    when that is a module, else as pkg; a package is its ``__init__``). ``exclude``: modules (and
    packages) left out of the graph."""
    paths = [p for pkg in packages for p in sources(pkg)]
    known = {module_name(p) for p in paths}

    def excluded(name: str) -> bool:
        return any(name == e or name.startswith(e + ".") for e in exclude)

    graph: dict[str, set[str]] = {}
    for path in paths:
        name = module_name(path)
        if excluded(name):
            continue
        targets = set()
        for module, imported_name in import_targets(path):
            # `from pkg import module` depends on that module; `from module import name` on the module
            target = f"{module}.{imported_name}" if f"{module}.{imported_name}" in known else module
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name and not excluded(target):
                targets.add(target)
        graph[name] = targets
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_the_import_graph_has_no_cycle():
    """codec/ and bitstream/ (the live package included), every import at any depth."""
    assert find_cycle(import_graph()) is None
