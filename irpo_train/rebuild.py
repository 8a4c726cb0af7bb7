"""The lineage as recorded, and one rebuild of each node from its record
(:mod:`irpo_train.reproduce` walks the lineage and compares the ids).

A node is read as it lies in the store (``versions/<id>/manifest.json``, ``policies/<id>/
card.json``), whether or not its content still hashes to its id: an edited record is rebuilt
from what it now says, and its rebuilt id then shows the edit. Each op's recipe calls the same
function that made the node, with the recorded parameters, on the rebuilt inputs:

=========  =====================================================================================
import     ``import_d4rl`` / ``import_parquet`` / ``import_minari`` of the recorded source
demos,     ``rollout.record`` of the demonstrator or of the rebuilt policy: goals, seed, keep,
rollout    step budget and goal order as recorded, the recorded step schema's dtypes
play       ``rollout.record_play``: episodes, seconds, seed
relabel    ``ops.relabel.relabel`` of the rebuilt play version
boost      ``ops.boost.boost`` of the rebuilt base and new versions with the recorded f and key
filter     ``ops.filter.filter_version`` with the recorded where, order_by and limit
bc         ``train.train_bc_on`` of the rebuilt dataset with the recorded hyperparameters
kl_ppo     ``train.train_ppo_from`` of the rebuilt π^0 with the recorded hyperparameters, preset,
           training goals, checkpoint selection and log
=========  =====================================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import Corrupted, InvalidData, NameExists, NotFound
from irpo_data.core.manifest import core_of, is_id, version_id
from irpo_data.core.policies import VOLATILE as POLICY_VOLATILE
from irpo_data.core.policies import policy_id
from irpo_train.progress import Reporter
from irpo_train.task import Task

VERSION_OPS = ("import", "demos", "rollout", "play", "relabel", "boost", "filter")
POLICY_OPS = ("bc", "kl_ppo")

INPUTS = {"rollout": 1, "relabel": 1, "boost": 2, "filter": 1, "bc": 1, "kl_ppo": 1}
"""How many inputs each op's record names (a rollout of the demonstrator none)."""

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
    raise NotFound(f"{node_id[:12]}…{whose} is neither a version nor a policy of {store.root}: "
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


def check_rebuildable(rec: Recorded, hints: dict[str, Any]) -> None:
    """Refuse, before any work, a node that cannot be rebuilt: an op without a recipe, an
    import whose source is missing or changed, a PPO card that does not say how its
    checkpoint was selected."""
    if rec.op not in (VERSION_OPS if rec.kind == "version" else POLICY_OPS):
        raise InvalidData(f"{rec.kind} {rec.label} was made by {rec.op!r}, which has no "
                          "recipe to rebuild it")
    wanted = INPUTS.get(rec.op, 0)
    if rec.op == "rollout" and rec.params.get("actor") != "policy":
        wanted = 0
    have = len(rec.record.get("parents") or []) if rec.kind == "version" else \
        int(bool(rec.record.get("dataset" if rec.op == "bc" else "init")))
    if have < wanted:
        raise InvalidData(f"{rec.kind} {rec.label} ({rec.op}) names {have} of the "
                          f"{wanted} inputs its op takes; it cannot be rebuilt")
    if rec.op == "import":
        from irpo_data.interop.sources import check_source

        check_source(rec.params, f"version {rec.label}")
    if rec.op == "kl_ppo" and _select_goals(rec, hints) is False:
        raise InvalidData(f"policy {rec.label}: its card does not record the goals that "
                          "selected its checkpoint (cards before select_goals was recorded); "
                          "reproduce the run that trained it instead")


def _select_goals(rec: Recorded, hints: dict[str, Any]) -> str | None | bool:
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


class Rebuilder:
    """Rebuilds recorded nodes into ``scratch``, each on the rebuilt inputs (``rebuilt``:
    recorded id -> rebuilt id, None when the rebuild kept nothing)."""

    def __init__(self, source, scratch, reporter: Reporter | None, hints: dict[str, Any],
                 workers: int = 1):
        self.source, self.scratch = source, scratch
        self.reporter = reporter or Reporter()
        self.hints, self.workers = hints, workers
        self.rebuilt: dict[str, str | None] = {}
        _keep_cards(source, scratch)

    def rebuild(self, rec: Recorded) -> str | None:
        """Rebuild ``rec`` (its inputs rebuilt before); its rebuilt id, or None."""
        self.rebuilt[rec.id] = None
        make = getattr(self, f"_{rec.op}")
        try:
            out = make(rec)
        except (KeyError, TypeError, IndexError) as e:  # an edited record without a setting
            raise InvalidData(f"its record lacks what its op needs ({type(e).__name__}: {e})"
                              ) from None
        self.rebuilt[rec.id] = out
        if out is not None:
            self._name_like(rec, out)
        return out

    def read(self, kind: str, node_id: str) -> dict[str, Any]:
        """The rebuilt record ``node_id`` of ``kind``, as the scratch store holds it."""
        sub = ("versions", "manifest.json") if kind == "version" else ("policies", "card.json")
        return fsutil.parse_json((self.scratch.root / sub[0] / node_id / sub[1]).read_bytes())

    def evaluation(self, record: dict[str, Any]) -> dict[str, Any]:
        """The evaluation ``record`` (of a run) done again on the rebuilt policy."""
        from irpo_train.train import evaluate_policy

        policy = self.rebuilt[record["policy"]]
        total = len(Task.of(record["task"]).goal_keys(record["goals"], record["seed"],
                                                      self.scratch))
        with self.reporter.rollout(f"eval {record.get('step') or ''}".strip(), total) as bar:
            result = evaluate_policy(self.scratch, policy, record["task"], record["goals"],
                                     seed=record["seed"], workers=self.workers, progress=bar)
        metrics = {k: v for k, v in result.items() if k not in ("policy", "task")}
        return self.scratch.record_eval(policy=policy, task=record["task"],
                                        goals=record["goals"], seed=record["seed"],
                                        metrics=metrics, run=record.get("run"),
                                        step=record.get("step"))

    # -- names: the recorded ones, so that a goal set naming a version by name finds it

    def _free_name(self, rec: Recorded) -> str | None:
        """The record's first name that is not an automatic one and is free in the scratch
        store (None: the store picks one)."""
        from irpo_data.core.refs import LOOKS_AUTO

        table = (self.scratch.version_refs if rec.kind == "version"
                 else self.scratch.policies.refs_table)
        taken = {n.lower() for n in table.scan().names}
        return next((n for n in rec.names if not LOOKS_AUTO.fullmatch(n)
                     and n.lower() not in taken), None)

    def _name_like(self, rec: Recorded, rebuilt: str) -> None:
        from irpo_data.core.refs import LOOKS_AUTO

        table = (self.scratch.version_refs if rec.kind == "version"
                 else self.scratch.policies.refs_table)
        for name in rec.names:
            try:
                table.create(name, rebuilt, auto=bool(LOOKS_AUTO.fullmatch(name)))
            except (NameExists, InvalidData):
                continue  # taken here already (by this node or another): the id still names it

    def _input(self, recorded: str) -> str:
        return self.rebuilt[recorded]

    # -- versions

    def _import(self, rec: Recorded) -> str:
        from irpo_data.interop import d4rl, minari, parquet

        p, task, name = rec.params, rec.record.get("task"), self._free_name(rec)
        if p["format"] == "d4rl":
            return d4rl.import_d4rl(self.scratch, p["file"], task=task, name=name,
                                    allow_nan=True).id
        if p["format"] == "parquet":
            return parquet.import_parquet(self.scratch, p["folder"], task=task, name=name,
                                          allow_nan=True).id
        inferred = p.get("task_inferred") is not None or p.get("task_derived")
        return minari.import_minari(self.scratch, p["dataset"], task=None if inferred else task,
                                    name=name, allow_nan=True).id

    def _demos(self, rec: Recorded) -> str | None:
        return self._rollout(rec)

    def _rollout(self, rec: Recorded) -> str | None:
        from irpo_train.rollout import ActorSpec, record

        p = rec.params
        if p.get("actor") == "demonstrator":
            ref = str(p.get("actor_ref", "demonstrator:pid")).partition(":")[2]
            spec = ActorSpec("demonstrator", ref, f"demonstrator:{ref}")
            parents: list[str] = []
        else:
            policy = self.scratch.policies.get(self._input(rec.record["parents"][0]))
            spec = ActorSpec("policy", str(policy.folder), f"policy:{policy.id}")
            parents = [policy.id]
        goals = self._goals(p["goals"])
        task = rec.record["task"]
        total = len(Task.of(task).goal_keys(goals, p["seed"], self.scratch))
        with self.reporter.rollout(f"{rec.op} {rec.label}", total) as bar:
            version, _ = record(self.scratch, task, spec, goals, seed=p["seed"],
                                keep=p.get("keep", "successful"), workers=self.workers,
                                name=self._free_name(rec), parents=parents, op=rec.op,
                                progress=bar, like=rec.record.get("schema"),
                                max_steps=p.get("max_steps"), order_seed=p.get("order_seed"))
        return None if version is None else version.id

    def _goals(self, goals: str) -> str:
        """A goal set naming a rebuilt version by id names its rebuilt id."""
        ref = goal_set_ref(goals)
        if ref is None or not is_id(ref) or self.rebuilt.get(ref) in (None, ref):
            return goals
        return goals[: len(goals) - len(ref)] + str(self.rebuilt[ref])

    def _play(self, rec: Recorded) -> str | None:
        from irpo_train.rollout import record_play

        p = rec.params
        version, _ = record_play(self.scratch, rec.record["task"], p["episodes"], p["seconds"],
                                 seed=p["seed"], workers=self.workers, name=self._free_name(rec))
        return None if version is None else version.id

    def _relabel(self, rec: Recorded) -> str | None:
        from irpo_data.ops.relabel import relabel

        version, _ = relabel(self.scratch, self._input(rec.record["parents"][0]),
                             task=rec.record["task"], name=self._free_name(rec))
        return None if version is None else version.id

    def _boost(self, rec: Recorded) -> str:
        from irpo_data.ops.boost import boost

        p, (base, new) = rec.params, rec.record["parents"][:2]
        return boost(self.scratch, self._input(base), self._input(new), f=p.get("f"),
                     key=p.get("key"), name=self._free_name(rec)).id

    def _filter(self, rec: Recorded) -> str:
        from irpo_data.ops.filter import filter_version

        p = rec.params
        return filter_version(self.scratch, self._input(rec.record["parents"][0]), p["where"],
                              order_by=p.get("order_by"), limit=p.get("limit"),
                              name=self._free_name(rec)).id

    # -- policies

    def _bc(self, rec: Recorded) -> str:
        from irpo_train.train import train_bc_on

        c = rec.record
        return train_bc_on(self.scratch, self._input(c["dataset"]), c["task"],
                           name=self._free_name(rec), reporter=self.reporter,
                           **c["hyperparameters"]).id

    def _kl_ppo(self, rec: Recorded) -> str:
        from irpo_train.train import train_ppo_from

        c = rec.record
        hyper = dict(c["hyperparameters"])
        preset = hyper.pop("preset", c.get("preset"))
        selection = c.get("selection") or {}
        select = _select_goals(rec, self.hints)
        folder = self.scratch.root / "checkpoints" / f"rebuild-{rec.id[:16]}"
        return train_ppo_from(self.scratch, self._input(c["init"]), c["task"],
                              name=self._free_name(rec), preset=preset,
                              train_goals=c.get("train_goals"),
                              select_every=int(selection.get("every", 0)) if select else 0,
                              select_goals=select or "sample:128", checkpoint_dir=folder,
                              callback=self.reporter.ppo(f"PPO {rec.label}"),
                              log=_log_of(c), **hyper).id


def _log_of(card: dict[str, Any]) -> str | None:
    """The ``log`` a PPO card was trained with: recorded, else read off its log's files."""
    if card.get("log"):
        return ",".join(card["log"])
    files = card.get("files") or {}
    formats = [f for f, present in (("csv", "progress.csv" in files),
                                    ("json", "progress.json" in files),
                                    ("tensorboard", any(n.startswith("events.out.tfevents")
                                                        for n in files))) if present]
    return ",".join(formats) or None


def _keep_cards(source, scratch) -> None:
    """The task cards kept in ``source`` (``irpo-data card add``) kept in ``scratch`` too."""
    folder = source.root / "cards"
    if folder.is_dir():
        for path in sorted(folder.glob("*.toml")):
            scratch.add_card(path)
