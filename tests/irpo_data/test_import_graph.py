"""The shape of the house: irpo_data's modules import one another without a cycle (imports made
at run time, in function bodies too; those under ``if TYPE_CHECKING`` are only for types), and
none of the layers below ``store.py`` imports it at run time."""

import ast
from pathlib import Path

import irpo_data

PACKAGE = Path(irpo_data.__file__).parent
LOWER = ("refs", "segments", "manifest", "integrity", "version", "boost", "query", "stats",
         "policies", "lineage", "plots", "ingest", "schema", "fsutil", "sandbox", "goals")


def _module(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _runtime_imports(tree: ast.AST) -> set[str]:
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    return {name: {m for m in _runtime_imports(ast.parse(path.read_text())) if m in modules
                   and m != name}
            for name, path in modules.items()}


def test_the_import_graph_of_irpo_data_has_no_cycle():
    graph = _graph()
    assert "irpo_data.store" in graph["irpo_data"]  # the walk sees real imports
    state: dict[str, int] = {}

    def walk(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if nxt == "irpo_data":  # the package's __init__ is the front door, not a layer
                continue
            assert state.get(nxt) != 1, "import cycle: " + " -> ".join([*path, node, nxt])
            if nxt not in state:
                walk(nxt, [*path, node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            walk(node, [])


def test_no_layer_below_the_store_imports_it_at_run_time():
    graph = _graph()
    for name in LOWER:
        assert "irpo_data.store" not in graph[f"irpo_data.{name}"], name
