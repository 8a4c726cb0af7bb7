"""The replay of a lineage's nodes into a scratch store (:mod:`irpo_train.replay.recorded` reads the
records, :mod:`irpo_train.replay.reproduce` walks them and compares the ids).

Each node is made again by its op's entry in :data:`irpo_train.replay.registry.OPS`, with the
recorded parameters, on the rebuilt inputs; :class:`Rebuilder` holds what the entries share: the
scratch store, the ids rebuilt so far, the names to give, the progress bars.
"""

from __future__ import annotations

from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.core.manifest import is_id
from irpo_data.core.refs import LOOKS_AUTO
from irpo_data.task.card import is_derived, read_card
from irpo_train.base.progress import Reporter
from irpo_train.loop.train import evaluate_policy
from irpo_train.replay.recorded import Recorded, goal_set_ref
from irpo_train.replay.registry import op_of
from irpo_train.task.task import Task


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
        """Rebuild ``rec`` (its inputs rebuilt before) by its op's entry; its rebuilt id, or
        None."""
        self.rebuilt[rec.id] = None
        op = op_of(rec)
        try:
            out = op.run(self, rec, op.params(rec), [self.rebuilt[i] for i in op.inputs(rec)])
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
        policy = self.rebuilt[record["policy"]]
        task = Task.of(record["task"])
        goals = task.goal_set(record["goals"], record["seed"], self.scratch)
        with self.reporter.rollout(f"eval {record.get('step') or ''}".strip(), len(goals),
                                   task) as bar:
            result = evaluate_policy(self.scratch, policy, task, goals,
                                     seed=record["seed"], workers=self.workers, progress=bar)
        metrics = {k: v for k, v in result.items() if k not in ("policy", "task", "goals")}
        return self.scratch.record_eval(policy=policy, task=record["task"],
                                        goals=record["goals"], seed=record["seed"],
                                        metrics=metrics, run=record.get("run"),
                                        step=record.get("step"))

    # -- names: the recorded ones, so that a goal set naming a version by name finds it

    def free_name(self, rec: Recorded) -> str | None:
        """The record's first name that is not an automatic one and is free in the scratch
        store (None: the store picks one)."""
        table = (self.scratch.version_refs if rec.kind == "version"
                 else self.scratch.policies.refs_table)
        taken = {n.lower() for n in table.scan().names}
        return next((n for n in rec.names if not LOOKS_AUTO.fullmatch(n)
                     and n.lower() not in taken), None)

    def _name_like(self, rec: Recorded, rebuilt: str) -> None:
        table = (self.scratch.version_refs if rec.kind == "version"
                 else self.scratch.policies.refs_table)
        for name in rec.names:
            try:
                table.create(name, rebuilt, auto=bool(LOOKS_AUTO.fullmatch(name)))
            except (NameExists, InvalidData):
                continue  # taken here already (by this node or another): the id still names it

    def goals(self, goals: str) -> str:
        """A goal set naming a rebuilt version by id names its rebuilt id."""
        ref = goal_set_ref(goals)
        if ref is None or not is_id(ref) or self.rebuilt.get(ref) in (None, ref):
            return goals
        return goals[: len(goals) - len(ref)] + str(self.rebuilt[ref])


def _keep_cards(source, scratch) -> None:
    """The task cards kept in ``source`` (``irpo-data card add``) kept in ``scratch`` too; a
    card that an import derived from its dataset's env spec is left for that import's rebuild
    to derive again (kept before it, the import would find it and record another op)."""
    folder, bad = source.root / "cards", getattr(source, "card_problems", {})
    if folder.is_dir() and not folder.is_symlink():
        for path in sorted(folder.glob("*.toml")):
            if f"cards/{path.name}" in bad:  # skipped in the source store: not rebuilt from
                continue
            if not is_derived(read_card(path, path.stem, follow_links=False)):
                scratch.add_card(path)
