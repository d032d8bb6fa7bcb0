"""The package reads as its design: each folder imports only from the folders before it
(``metapg_gp/__init__.py`` lists the order), and no two modules import each other, even
through others (no import circle). Every import statement counts: at module level, under
``if TYPE_CHECKING``, and inside function bodies (a lazy import is a dependency too; it only
runs later)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = (
    ("errors", "status", "plugins", "registry"),
    ("language",),
    ("primitives",),          # the paper's language, built on language/
    ("genome",),
    ("zoo", "formulas"),
    ("train",),
    ("envs",),
    ("scoring",),
    ("search",),
    ("reports",),
    ("cli",),
)
RANK = {name: k for k, names in enumerate(LAYERS) for name in names}


def _room(module: str) -> str | None:
    """``metapg_gp.search.store`` -> ``search``; ``primitives.x`` -> ``primitives``."""
    parts = module.split(".")
    if parts[0] == "primitives":
        return "primitives"
    if parts[0] != "metapg_gp" or len(parts) < 2:
        return None
    return parts[1]


def _sources() -> list[Path]:
    files = sorted((ROOT / "metapg_gp").rglob("*.py")) + sorted((ROOT / "primitives").glob("*.py"))
    return [f for f in files if f != ROOT / "metapg_gp" / "__init__.py"]


def _module(path: Path) -> str:
    """``metapg_gp/search/store.py`` -> ``metapg_gp.search.store``; a package's
    ``__init__.py`` is the package."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(path: Path, modules: set[str], own: str | None = None) -> set[str]:
    """The modules of ``modules`` that ``path`` imports by name, anywhere in the file: ``from
    a.b import c`` names ``a.b.c`` when that is a module, else ``a.b``. (Importing ``a.b.c``
    also runs the package ``a.b``; that implied edge is left out, or every package whose
    ``__init__`` imports its own modules would be a circle.)"""
    own = own or _module(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([node.module] if node.module else []))
            found |= {f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                      for a in node.names}
    return (found & modules) - {own}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One import path through ``component`` that returns to where it started."""
    start, members = component[0], set(component)
    path, seen = [start], {start}
    while True:
        nxt = sorted(graph[path[-1]] & members)
        back = [w for w in nxt if w in seen]
        if back:
            return path[path.index(back[0]):] + [back[0]]
        path.append(nxt[0])
        seen.add(nxt[0])


def test_no_import_circle() -> None:
    files = sorted((ROOT / "metapg_gp").rglob("*.py")) + sorted((ROOT / "primitives").glob("*.py"))
    modules = {_module(f) for f in files}
    graph = {_module(f): _imported(f, modules) for f in files}
    circles = [" -> ".join(_cycle(graph, c)) for c in _circles(graph)]
    assert not circles, f"import circles: {circles}"


def test_the_circle_check_sees_lazy_imports(tmp_path: Path) -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(graph) == [["a", "b", "c"]] and _cycle(graph, ["a", "b", "c"]) == \
        ["a", "b", "c", "a"]
    (tmp_path / "m.py").write_text("def f():\n    from x.y import z\n")
    assert _imported(tmp_path / "m.py", {"x.y", "x.y.z", "x.m"}, own="x.m") == {"x.y.z"}


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_only_to_earlier_layers(path: Path) -> None:
    rel = path.relative_to(ROOT).with_suffix("")
    own = _room(".".join(rel.parts))
    assert own in RANK, f"{rel} is in no layer; add it to LAYERS and the package docstring"
    tree = ast.parse(path.read_text())
    bad = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
            if node.module == "metapg_gp":
                names = [f"metapg_gp.{a.name}" for a in node.names]
        for name in names:
            room = _room(name)
            if room is not None and room in RANK and RANK[room] > RANK[own]:
                bad.append(f"line {node.lineno}: {name}")
    assert not bad, f"{rel} ({own}) imports a later layer: {bad}"


def test_every_room_is_a_layer() -> None:
    rooms = {p.name for p in (ROOT / "metapg_gp").iterdir()
             if p.is_dir() and (p / "__init__.py").exists()}
    rooms |= {p.stem for p in (ROOT / "metapg_gp").glob("*.py")} - {"__init__"}
    assert rooms <= set(RANK), rooms - set(RANK)
