"""The lineage as its records in the store say, and how a rebuilt record differs from one.

A node is read as it lies in the store (``versions/<id>/manifest.json``, ``policies/<id>/
card.json``), whether or not its content still hashes to its id: an edited record is rebuilt
from what it now says (:mod:`irpo_train.replay.rebuild`), and its rebuilt id then shows the edit.
:func:`lineage` orders the nodes parents first;
:func:`irpo_train.replay.registry.check_rebuildable` refuses, before any work, a node that cannot be
rebuilt; :func:`first_difference` names the first field where a
rebuilt record differs, the node's inputs looked at first.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import Corrupted, NotFound
from irpo_data.core.manifest import core_of, is_id, version_id
from irpo_data.core.policies import VOLATILE as POLICY_VOLATILE
from irpo_data.core.policies import policy_id

ORDER = {
    "version": ("task", "op", "parents", "schema", "grid", "episodes", "steps", "segments",
                "files"),
    "policy": ("algo", "task", "dataset", "init", "reference", "preset", "train_goals", "log",
               "hyperparameters", "seed", "lambda", "files", "metrics", "selection", "curve"),
    "eval": ("policy", "task", "goals", "seed", "run", "step", "metrics"),
}
"""Where to look first for the field that differs: a node's inputs, then what it made."""

ABSENT = type("Absent", (), {"__repr__": lambda self: "(absent)"})()
"""A key one record has and the other lacks (told apart from a null)."""

VOLATILE = {"version": ("id", "created", "code_version"), "policy": POLICY_VOLATILE,
            "eval": ("id", "created", "code_version")}


@dataclass(frozen=True)
class Recorded:
    """A node of the lineage as its record in the store says."""

    kind: str
    """``version`` or ``policy``."""
    id: str
    record: dict[str, Any]
    names: tuple[str, ...]
    intact: bool
    """Its content hashes to its id (False: the record was edited)."""
    goal_set: str | None = None
    """The id of the version a rollout's goal set names (``uncovered:v3``), if any."""

    @property
    def op(self) -> str:
        if self.kind == "version":
            return str(self.record["op"].get("kind"))
        return str(self.record.get("algo"))

    @property
    def params(self) -> dict[str, Any]:
        if self.kind != "version":
            return {}
        return self.record["op"].get("params") or {}

    @property
    def label(self) -> str:
        return self.names[0] if self.names else self.id[:12]

    @property
    def inputs(self) -> list[str]:
        """The ids this node was made from, each once: parents, and a rollout's goal set."""
        if self.kind == "policy":
            ids = [self.record.get("dataset"), self.record.get("init"),
                   self.record.get("reference")]
        else:
            ids = [*(self.record.get("parents") or []), self.goal_set]
        return list(dict.fromkeys(i for i in ids if i))


def goal_set_ref(goals: Any) -> str | None:
    """The version a goal set names (``uncovered:[N:]REF``, ``worst:N:REF``), else None."""
    if not isinstance(goals, str):
        return None
    if goals.startswith("uncovered:"):
        body = goals[len("uncovered:"):]
        count, sep, ref = body.partition(":")
        return ref if sep and count.isdigit() else body
    if goals.startswith("worst:"):
        return goals[len("worst:"):].partition(":")[2] or None
    return None


def read_node(store, node_id: str, index: dict[str, list[str]], child: str | None = None
              ) -> Recorded:
    """The record of ``node_id`` in ``store`` (a version's manifest or a policy's card)."""
    for kind, path in (("version", store.root / "versions" / node_id / "manifest.json"),
                       ("policy", store.root / "policies" / node_id / "card.json")):
        if not (is_id(node_id) and path.is_file()):
            continue
        why = store.checks.outside(path)
        if why is not None:
            raise Corrupted(f"{path.relative_to(store.root)}: {why}; it cannot be rebuilt")
        try:
            record = fsutil.parse_json(path.read_bytes())
        except (OSError, ValueError, UnicodeDecodeError):
            raise Corrupted(f"{path.relative_to(store.root)} is not JSON; it cannot be rebuilt"
                            ) from None
        _check_shape(record, kind, path.relative_to(store.root))
        digest = (version_id(core_of(record)) if kind == "version" else policy_id(record))
        ref = goal_set_ref(record["op"].get("params", {}).get("goals")) \
            if kind == "version" else None
        goal_set = None if ref is None else store.resolve(ref)  # a name: the store's version
        return Recorded(kind, node_id, record, tuple(index.get(node_id, ())), digest == node_id,
                        goal_set)
    whose = f" (an input of {child[:12]}…)" if child else ""
    raise NotFound(f"{node_id[:12]}…{whose} is neither a version nor a policy of {store.location}: "
                   "its lineage cannot be rebuilt")


def _check_shape(record: Any, kind: str, where: Path) -> None:
    ok = isinstance(record, dict)
    if ok and kind == "version":
        ok = isinstance(record.get("op"), dict) and isinstance(record.get("parents"), list) \
            and isinstance(record["op"].get("params", {}), dict)
    elif ok:
        ok = isinstance(record.get("hyperparameters"), dict)
    if not ok:
        raise Corrupted(f"{where} is not a {kind} record; it cannot be rebuilt")


def lineage(store, heads: list[str]) -> list[Recorded]:
    """Every node that ``heads`` come from, and the heads, parents before children: the
    post-order of a depth-first walk that takes each node's inputs in the order its record names
    them (iterative, so a run of thousands of steps walks as well)."""
    index = store.name_index()
    nodes: dict[str, Recorded] = {}
    order: list[str] = []
    for head in heads:
        stack: list[tuple[str, str | None, bool]] = [(head, None, False)]
        on_path: set[str] = set()
        while stack:
            nid, child, expanded = stack.pop()
            if expanded:  # its inputs are placed: the node follows them
                on_path.discard(nid)
                order.append(nid)
                continue
            if nid in on_path:
                raise Corrupted(f"the lineage of {head[:12]}… loops through {nid[:12]}…")
            if nid in nodes:
                continue
            rec = read_node(store, nid, index, child)
            nodes[nid] = rec
            on_path.add(nid)
            stack.append((nid, child, True))
            stack += [(i, nid, False) for i in reversed(rec.inputs) if i not in nodes]
    return [nodes[i] for i in order]


def run_targets(run: dict[str, Any]) -> list[str]:
    """What a cycle's run made: the outputs of its steps, in order (an empty rollout none)."""
    kinds = ("demos", "bc", "ppo", "rollout", "boost")
    outs = [s.get("output") for s in run.get("steps", []) if s.get("kind") in kinds]
    start = (run.get("config") or {}).get("start")
    return list(dict.fromkeys(i for i in [start, *outs] if isinstance(i, str) and is_id(i)))


def eval_inputs(store, run: dict[str, Any]) -> list[dict[str, Any]]:
    """The evaluation records of ``run``, oldest first."""
    return [r for r in store.evals() if r.get("run") == run["id"]]


def select_goals(rec: Recorded, hints: dict[str, Any]) -> str | None | bool:
    """The goals that scored a PPO card's checkpoints (its ``select_goals``, else the run's):
    None without checkpoint selection, False when neither says."""
    selection = rec.record.get("selection")
    if not selection:
        return None
    goals = selection.get("select_goals") or hints.get("select_goals", {}).get(rec.id)
    return goals or False


def first_difference(recorded: dict[str, Any], rebuilt: dict[str, Any], kind: str
                     ) -> tuple[str, Any, Any] | None:
    """The first field (dotted path) whose value differs between two records of ``kind``, with
    both values; the record's inputs are looked at first (:data:`ORDER`). None when the two
    have the same content."""
    skip = VOLATILE[kind]
    a = {k: v for k, v in recorded.items() if k not in skip}
    b = {k: v for k, v in rebuilt.items() if k not in skip}
    return _diff(a, b, "", ORDER[kind])


def _diff(a: Any, b: Any, path: str, order: tuple[str, ...] = ()) -> tuple[str, Any, Any] | None:
    if _same(a, b):
        return None
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in order if k in a or k in b]
        keys += sorted((set(a) | set(b)) - set(keys), key=str)
        for k in keys:
            found = _diff(a.get(k, ABSENT), b.get(k, ABSENT), f"{path}.{k}" if path else str(k))
            if found is not None:
                return found
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = _diff(x, y, f"{path}[{i}]")
            if found is not None:
                return found
    return path or "record", _shown(a), _shown(b)


def _same(a: Any, b: Any) -> bool:
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def _shown(value: Any) -> Any:
    """A value as a message shows it: scalars as they are, a list or object by its size."""
    if value is ABSENT:
        return "(absent)"
    if isinstance(value, dict):
        return f"{{{len(value)} fields}}"
    if isinstance(value, list):
        return f"[{len(value)} items]"
    return value
