"""The import graph of ``backend/app``: no import circle, no route module imports another, and
only the app factory imports the routes.

The graph is read from the source with :mod:`ast`: every ``import`` and ``from … import`` that
runs, at module level or inside a function (a function-local import closes a circle as surely
as a top-level one, only later). Imports under ``if TYPE_CHECKING:`` never run and are left
out. ``from package import name`` is an edge to ``package.name`` when that is a module of
``backend/app``, else to ``package``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
APP = ROOT / "backend" / "app"
ROUTES = "backend.app.api.routes"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


class _Imports(ast.NodeVisitor):
    """The absolute names a module imports (``if TYPE_CHECKING:`` bodies skipped)."""

    def __init__(self, module: str, is_package: bool) -> None:
        self.package = module if is_package else module.rpartition(".")[0]
        self.found: list[tuple[str, list[str]]] = []

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.found.append((alias.name, []))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.package.split(".")
            base = base[: len(base) - (node.level - 1)]
            module = ".".join([*base, *([node.module] if node.module else [])])
        else:
            module = node.module or ""
        self.found.append((module, [a.name for a in node.names]))


def import_graph(root: Path = APP) -> dict[str, set[str]]:
    """Module → the modules of ``root`` it imports."""
    files = {_module_name(p): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        visitor = _Imports(name, path.name == "__init__.py")
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        edges: set[str] = set()
        for module, names in visitor.found:
            for n in names:
                if f"{module}.{n}" in files:
                    edges.add(f"{module}.{n}")
                elif module in files:
                    edges.add(module)
            if not names and module in files:
                edges.add(module)
        edges.discard(name)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:  # noqa: C901 - Tarjan's algorithm in its textbook form
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def route_to_route(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """(importer, imported) pairs where both are route modules."""

    def is_route(m: str) -> bool:
        return m.startswith(ROUTES + ".")

    return sorted((a, b) for a, es in graph.items() if is_route(a) for b in es if is_route(b))


def test_backend_app_has_no_import_circle() -> None:
    found = cycles(import_graph())
    assert found == [], "import circles in backend/app:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_no_route_module_imports_another() -> None:
    found = route_to_route(import_graph())
    assert found == [], "route modules importing route modules (move the shared logic below):\n" + (
        "\n".join(f"{a} → {b}" for a, b in found)
    )


def test_only_the_app_factory_imports_route_modules() -> None:
    """The routes are the top layer: the 3D view and the rest call the logic below them."""
    graph = import_graph()
    importers = sorted(
        a
        for a, es in graph.items()
        if not a.startswith(ROUTES) and any(b.startswith(ROUTES + ".") for b in es)
    )
    assert importers == ["backend.app.main"]


def _write(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / "backend" / "app" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return root / "backend" / "app"


@pytest.fixture
def fake_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    return tmp_path


def test_the_graph_sees_function_local_relative_and_package_imports(fake_root: Path) -> None:
    app = _write(
        fake_root,
        {
            "__init__.py": "",
            "a.py": "def f():\n    from backend.app import b\n",
            "b.py": "from .c import x\n",
            "c.py": "import backend.app.a\nx = 1\n",
            "api/__init__.py": "",
            "api/routes/__init__.py": "",
            "api/routes/one.py": "from backend.app.api.routes import two\n",
            "api/routes/two.py": "from ..convert import y\n",
            "api/convert.py": "y = 2\n",
        },
    )
    graph = import_graph(app)
    assert graph["backend.app.a"] == {"backend.app.b"}
    assert graph["backend.app.b"] == {"backend.app.c"}
    assert graph["backend.app.c"] == {"backend.app.a"}
    assert graph["backend.app.api.routes.two"] == {"backend.app.api.convert"}
    assert cycles(graph) == [["backend.app.a", "backend.app.b", "backend.app.c"]]
    assert route_to_route(graph) == [("backend.app.api.routes.one", "backend.app.api.routes.two")]


def test_type_checking_imports_do_not_count(fake_root: Path) -> None:
    app = _write(
        fake_root,
        {
            "__init__.py": "",
            "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    from backend.app.b import B\nelse:\n    import backend.app.c\n",
            "b.py": "from backend.app import a\n",
            "c.py": "",
        },
    )
    graph = import_graph(app)
    assert graph["backend.app.a"] == {"backend.app.c"}
    assert cycles(graph) == []
