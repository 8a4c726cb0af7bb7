"""The history DAG: datasets and policies, each naming what it came from."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from irpo_data.core.manifest import ManifestDamaged, is_id, read_manifest

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore


def node(store: StoreCore, node_id: str, index: dict[str, list[str]] | None = None
         ) -> dict[str, Any]:
    """One node of the DAG: a version (its manifest) or a policy (its card). ``index`` is
    ``StoreCore.name_index()``, read once by callers that visit many nodes."""
    index = store.name_index() if index is None else index
    vpath = store.root / "versions" / node_id / "manifest.json"
    if is_id(node_id) and vpath.is_file():
        try:
            m = read_manifest(vpath, node_id)
        except (OSError, ManifestDamaged) as e:
            return _damaged(node_id, index, f"version manifest: {e}")
        return {"kind": "version", "id": node_id, "names": index.get(node_id, []),
                "op": m["op"].get("kind"), "params": m["op"].get("params", {}),
                "parents": m["parents"], "episodes": m["episodes"], "steps": m["steps"],
                "created": m.get("created")}
    ppath = store.root / "policies" / node_id / "card.json"
    if is_id(node_id) and ppath.is_file():
        c, why = store.policies.card_problem(node_id)
        if why is not None:
            return _damaged(node_id, index, f"policy card: {why}")
        parents = [p for p in (c.get("dataset"), c.get("init"), c.get("reference")) if p]
        return {"kind": "policy", "id": node_id, "names": index.get(node_id) or [c.get("name")],
                "op": c.get("algo"),
                "params": c.get("hyperparameters", {}), "parents": list(dict.fromkeys(parents)),
                "created": c.get("created")}
    return {"kind": "missing", "id": node_id, "names": [], "op": None, "params": {},
            "parents": []}


def _damaged(node_id: str, index: dict[str, list[str]], why: str) -> dict[str, Any]:
    return {"kind": "damaged", "id": node_id, "names": index.get(node_id, []), "op": None,
            "params": {"problem": why}, "parents": []}


def log(store: StoreCore, start_id: str, index: dict[str, list[str]] | None = None
        ) -> list[dict[str, Any]]:
    """Every ancestor of ``start_id`` (itself first), breadth first, each once, with its depth."""
    index = store.name_index() if index is None else index
    seen: dict[str, dict[str, Any]] = {}
    frontier = [(start_id, 0)]
    while frontier:
        nid, depth = frontier.pop(0)
        if nid in seen:
            continue
        entry = node(store, nid, index) | {"depth": depth}
        seen[nid] = entry
        frontier += [(p, depth + 1) for p in entry["parents"]]
    return list(seen.values())
