"""One rebuild of each node of a lineage from its record (:mod:`irpo_train.recorded` reads the
records, :mod:`irpo_train.reproduce` walks them and compares the ids).

Each op's recipe calls the function that made the node, with the recorded parameters, on the
rebuilt inputs:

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

from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.core.manifest import is_id
from irpo_train.progress import Reporter
from irpo_train.recorded import Recorded, goal_set_ref, select_goals
from irpo_train.task import Task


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
        task = Task.of(record["task"])
        total = len(task.goal_keys(record["goals"], record["seed"], self.scratch))
        with self.reporter.rollout(f"eval {record.get('step') or ''}".strip(), total,
                                   task) as bar:
            result = evaluate_policy(self.scratch, policy, record["task"], record["goals"],
                                     seed=record["seed"], workers=self.workers, progress=bar)
        metrics = {k: v for k, v in result.items() if k not in ("policy", "task", "goals")}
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
        with self.reporter.rollout(f"{rec.op} {rec.label}", total, Task.of(task)) as bar:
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
        from irpo_train.bc import SETTINGS_BEFORE
        from irpo_train.train import train_bc_on

        c = rec.record
        hyper = {**SETTINGS_BEFORE, **c["hyperparameters"]}  # absent: what the run did
        return train_bc_on(self.scratch, self._input(c["dataset"]), c["task"],
                           name=self._free_name(rec), reporter=self.reporter, **hyper).id

    def _kl_ppo(self, rec: Recorded) -> str:
        from irpo_train.kl_ppo import SETTINGS_BEFORE
        from irpo_train.train import train_ppo_from

        c = rec.record
        hyper = dict(c["hyperparameters"])
        for setting, before in SETTINGS_BEFORE.items():  # absent: the card predates it, and
            hyper.setdefault(setting, before)  # the preset's value is not what the run did
        preset = hyper.pop("preset", c.get("preset"))
        selection = c.get("selection") or {}
        select = select_goals(rec, self.hints)
        folder = self.scratch.root / "checkpoints" / f"rebuild-{rec.id[:16]}"
        return train_ppo_from(self.scratch, self._input(c["init"]), c["task"],
                              name=self._free_name(rec), preset=preset,
                              train_goals=c.get("train_goals"),
                              select_every=int(selection.get("every", 0)) if select else 0,
                              select_goals=select or "sample:128",
                              select_seed=selection.get("seed"), checkpoint_dir=folder,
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
