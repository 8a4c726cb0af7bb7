"""The shape of the house, read from the imports of the source (every import counts: at module
level, in function bodies and under ``if TYPE_CHECKING``).

irpo_data is built in rooms, each on the ones below it::

    store.py, __init__.py   the front door: Store = the core + one method per operation
    views/                  what users read: SQL over the store, plots
    ops/, interop/          operations on the core (boost, filter, relabel, stats, lineage, goal
                            sets),
                            imports and exports (Minari, D4RL, Parquet)
    core/                   the storage core: segments, refs, manifests, versions, policies,
                            records, integrity, StoreCore
    task/                   the task model: cards, goal grids, success rules, indicators f
    base/                   errors, safe file writes, the DuckDB sandbox

A module imports modules of its own room or of a room below, never one beside or above it, and no
two modules import each other, even for types. irpo_data imports nothing of irpo_train or the
CLI; irpo_train nothing of the CLI.
"""

import ast
import shutil
from pathlib import Path

import irpo_cli
import irpo_data
import irpo_train

RANK = {"base": 0, "task": 1, "core": 2, "ops": 3, "interop": 3, "views": 4, "": 5}
FRONT = ("irpo_data", "irpo_data.store")


def module_name(path: Path, package: Path, top: str) -> str:
    parts = path.relative_to(package).with_suffix("").parts
    parts = parts[:-1] if parts[-1] == "__init__" else parts
    return ".".join((top, *parts))


def imports_of(tree: ast.AST) -> set[str]:
    """Every module a source names in an import, anywhere in it."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def import_graph(package: Path, top: str) -> dict[str, set[str]]:
    """module -> the modules of the same package that it imports (a package's ``__init__`` is
    left out as a target when a submodule of it is named: ``from a.b import c`` imports a.b.c)."""
    modules = {module_name(p, package, top): p for p in package.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        named = {m for m in imports_of(ast.parse(path.read_text())) if m in modules and m != name}
        graph[name] = {m for m in named if not any(o.startswith(m + ".") for o in named)}
    return graph


def room_of(module: str, front: tuple[str, ...] = FRONT) -> str:
    """``irpo_data.core.refs`` -> ``core``; the front door's modules -> ``""``."""
    parts = module.split(".")
    return "" if module in front else parts[1]


def layer_problems(graph: dict[str, set[str]], rank: dict[str, int] = RANK,
                   front: tuple[str, ...] = FRONT) -> list[str]:
    """Each import that reaches beside or above its own room, and each module outside a room
    (``rank``: room -> its floor, the front door ``""`` on top; irpo_data's by default)."""
    problems = []
    for name, targets in sorted(graph.items()):
        room = room_of(name, front)
        if room not in rank:
            problems.append(f"{name} lies in no room of {sorted(r for r in rank if r)}")
            continue
        for target in sorted(targets):
            other = room_of(target, front)
            if other != room and rank.get(other, 99) >= rank[room]:
                problems.append(f"{name} ({room or 'front door'}) imports {target} "
                                f"({other or 'front door'}), a room not below it")
    return problems


def cycles(graph: dict[str, set[str]], skip: tuple[str, ...] = ()) -> list[str]:
    """Each import cycle found by a depth-first walk, as ``a -> b -> a``."""
    state: dict[str, int] = {}
    found: list[str] = []

    def walk(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if nxt in skip:
                continue
            if state.get(nxt) == 1:
                found.append(" -> ".join([*path, node, nxt]))
            elif nxt not in state:
                walk(nxt, [*path, node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            walk(node, [])
    return found


def _package(module) -> Path:
    return Path(module.__file__).parent


def test_irpo_data_imports_only_rooms_below_and_has_no_cycle():
    graph = import_graph(_package(irpo_data), "irpo_data")
    assert "irpo_data.core.store" in graph["irpo_data.store"]  # the walk sees real imports
    assert layer_problems(graph) == []
    assert cycles(graph, skip=("irpo_data",)) == []


def test_a_planted_upward_import_is_found(tmp_path):
    copy = tmp_path / "irpo_data"
    shutil.copytree(_package(irpo_data), copy, ignore=shutil.ignore_patterns("__pycache__"))
    segments = copy / "core" / "segments.py"
    segments.write_text(segments.read_text() + "\nif TYPE_CHECKING:\n"
                        "    from irpo_data.ops.boost import boost\n")
    graph = import_graph(copy, "irpo_data")
    assert layer_problems(graph) == [
        "irpo_data.core.segments (core) imports irpo_data.ops.boost (ops), a room not below it"]
    assert any("irpo_data.core.segments -> irpo_data.ops.boost" in c for c in cycles(graph))


def test_a_module_beside_the_rooms_is_found(tmp_path):
    copy = tmp_path / "irpo_data"
    shutil.copytree(_package(irpo_data), copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "helpers.py").write_text("from irpo_data.core.store import StoreCore\n")
    problems = layer_problems(import_graph(copy, "irpo_data"))
    assert problems == ["irpo_data.helpers lies in no room of "
                        "['base', 'core', 'interop', 'ops', 'task', 'views']"]


def test_the_packages_import_downwards_only():
    data = _package(irpo_data).rglob("*.py")
    assert not {m for p in data for m in imports_of(ast.parse(p.read_text()))
                if m.split(".")[0] in ("irpo_train", "irpo_cli")}
    train = list(_package(irpo_train).rglob("*.py"))
    assert not {m for p in train for m in imports_of(ast.parse(p.read_text()))
                if m.split(".")[0] == "irpo_cli"}
    assert cycles(import_graph(_package(irpo_train), "irpo_train"), skip=("irpo_train",)) == []
    assert cycles(import_graph(_package(irpo_cli), "irpo_cli"), skip=("irpo_cli",)) == []
