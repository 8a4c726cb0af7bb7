"""Rebuild a version, a policy or a cycle's run from its lineage, and compare every id.

Each version's manifest records the operation that made it with its parameters and seeds, each
policy's card its trainer, hyperparameters and seed, and both are named by the sha256 of that
content (with the checksums of their files). So a history can be replayed::

    for node in the target's lineage, parents before children:
        rebuild node in a scratch store, from its recorded op and parameters,
                     on the rebuilt parents (not the recorded ones)
        node is "same" when the rebuilt id is the recorded id

Imports read their recorded source files again (refused, before anything is rebuilt, when one is
missing or changed: :mod:`irpo_data.interop.sources`); demonstrator and policy rollouts, play,
BC, KL-PPO, boosts, relabels and filters run again with the recorded settings
(each by its op's entry in :mod:`irpo_train.replay.registry`, on the records that
:mod:`irpo_train.replay.recorded` reads). A node whose
rebuilt id differs names the first field of its record that differs; every node below it then
differs too, since its inputs do. A run's evaluations are replayed and compared the same way.
The store that holds the history is only read.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import irpo_data
from irpo_data.base import fsutil, outputs
from irpo_data.base.errors import InvalidData, IrpoError
from irpo_data.core.records import read_run
from irpo_train.base.progress import Reporter
from irpo_train.replay.rebuild import Rebuilder
from irpo_train.replay.recorded import (
    Recorded,
    eval_inputs,
    first_difference,
    lineage,
    run_targets,
)
from irpo_train.replay.registry import check_rebuildable
from irpo_train.rollouts.rollout import check_workers
from irpo_train.task.cycle_config import CycleConfig


@dataclass
class NodeCheck:
    """One node of the lineage, rebuilt (or not) and compared with its record."""

    kind: str
    """``version``, ``policy`` or ``eval`` (a run's evaluation record)."""
    id: str
    """The recorded id."""
    op: str
    label: str
    """Its first name, else its short id."""
    status: str = "differs"
    """``same`` or ``differs`` (``field`` or ``note`` says how)."""
    rebuilt: str | None = None
    field: str | None = None
    """The first field of the record whose rebuilt value differs (dotted: ``op.params.kept``)."""
    recorded_value: Any = None
    rebuilt_value: Any = None
    note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Reproduction:
    """What :func:`reproduce` found: each node, parents first."""

    target: str
    kind: str
    """What the target is: ``version``, ``policy`` or ``run``."""
    nodes: list[NodeCheck] = field(default_factory=list)
    scratch: str | None = None
    """The store the nodes were rebuilt in, where it was kept (``scratch`` given)."""

    @property
    def same(self) -> bool:
        """Every node rebuilt with its recorded id."""
        return all(n.status == "same" for n in self.nodes)


Progress = Callable[[int, int, NodeCheck], None]


def reproduce(store, target: str, *, scratch: str | Path | None = None,
              reporter: Reporter | None = None, progress: Progress | None = None,
              workers: int = 1) -> Reproduction:
    """Rebuild ``target`` (a version, a policy or a run: name, id or prefix) and its whole
    lineage in a scratch store and compare each rebuilt id with the recorded one.

    ``scratch``: a new (or empty) folder outside ``store`` that keeps the rebuilt store; None
    rebuilds in a temporary folder that is removed. ``progress(done, total, node)`` hears of
    each node before it is rebuilt (``done`` nodes finished); ``reporter`` shows the
    trainers' and rollouts' own progress. Nothing is written to ``store``."""
    check_workers(workers)
    kind, target_id = store.find(target)
    run = None
    if kind == "run":
        run = read_run(store, target_id)
        heads = run_targets(run)
    else:
        heads = [target_id]
    nodes = lineage(store, heads)
    hints = _run_hints(run)
    for rec in nodes:  # sources checked, recipes complete: refused before any work
        check_rebuildable(rec, hints)
    evals = eval_inputs(store, run) if run is not None else []
    folder, keep = _scratch_folder(store, scratch)
    out = Reproduction(target, kind, scratch=str(keep) if keep else None)
    finished = False
    try:
        rebuilder = Rebuilder(store, irpo_data.init_store(folder), reporter, hints, workers)
        total = len(nodes) + len(evals)
        for i, rec in enumerate(nodes):
            check = NodeCheck(rec.kind, rec.id, rec.op, rec.label)
            if progress is not None:
                progress(i, total, check)
            _rebuild_one(rebuilder, rec, check)
            out.nodes.append(check)
        for j, record in enumerate(evals):
            check = NodeCheck("eval", record["id"], "eval", str(record.get("step")))
            if progress is not None:
                progress(len(nodes) + j, total, check)
            if rebuilder.rebuilt.get(record["policy"]) is None:
                check.note = f"its policy {record['policy'][:12]}… was not rebuilt"
            else:
                _compare(check, record, rebuilder.evaluation(record), "eval")
            out.nodes.append(check)
        finished = True
    finally:
        if keep is not None and finished:
            _publish(folder, keep)
        else:  # a temporary store, or one that did not finish: nothing of it stays
            shutil.rmtree(folder, ignore_errors=True)
    return out


def _rebuild_one(rebuilder: Rebuilder, rec: Recorded, check: NodeCheck) -> None:
    missing = [i for i in rec.inputs if rebuilder.rebuilt.get(i) is None]
    if missing:  # an input kept nothing (a rollout without a success) or failed
        rebuilder.rebuilt[rec.id] = None
        check.note = f"its input {missing[0][:12]}… was not rebuilt"
        return
    try:
        rebuilt_id = rebuilder.rebuild(rec)
    except IrpoError as e:  # refused by its op, as the recorded settings now read
        check.note = f"its rebuild was refused: {e}"
        return
    if rebuilt_id is None:
        check.field = "episodes"
        check.note = "the rebuild kept no episode: nothing was committed"
        return
    _compare(check, rec.record, rebuilder.read(rec.kind, rebuilt_id), rec.kind)
    if not rec.intact and check.note is None:
        check.note = "its record does not hash to its id: it was edited after it was made"


def _compare(check: NodeCheck, recorded: dict[str, Any], rebuilt: dict[str, Any],
             kind: str) -> None:
    check.rebuilt = rebuilt.get("id")
    if check.rebuilt == check.id:
        check.status = "same"
        return
    check.status = "differs"
    found = first_difference(recorded, rebuilt, kind)
    if found is None:
        check.note = ("the record's content does not hash to its id (it was edited); the "
                      "rebuild matches the edited content")
    else:
        check.field, check.recorded_value, check.rebuilt_value = found


def _run_hints(run: dict[str, Any] | None) -> dict[str, Any]:
    """What a run's config says of its PPO steps that cards before ``select_goals`` was
    recorded do not: the goals that scored each π_k*'s checkpoints."""
    if run is None:
        return {}
    config = CycleConfig.from_record(run["config"])
    plan = config.check()
    select = plan.select.spec if plan.select is not None else None
    return {"select_goals": {s["output"]: select for s in run["steps"]
                             if s.get("kind") == "ppo" and s.get("output")}}


SCRATCH_PREFIX = "irpo-reproduce-"
"""The temporary scratch stores' prefix (then the pid), in the system's temporary folder."""


def _scratch_folder(store, scratch: str | Path | None) -> tuple[Path, Path | None]:
    """(the folder to rebuild in, where it is kept at the end, or None: a temporary store).

    A kept store (``scratch``: a new or empty folder outside every store) is rebuilt under a
    staging name beside it and renamed into place when the rebuild ends, so a reproduce killed
    midway leaves no half store under that name; the next one there removes what it left,
    as it does a killed one's temporary store."""
    if scratch is None:
        temp = Path(tempfile.gettempdir())
        fsutil.remove_dead_temporaries(temp, SCRATCH_PREFIX)
        return Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")), None
    final = Path(scratch)
    if final.is_symlink():
        raise InvalidData(f"--scratch {final} is a symlink; a scratch store is made in a new "
                          "folder of its own")
    if final.exists() and (not final.is_dir() or any(final.iterdir())):
        raise InvalidData(f"--scratch {final} is not an empty folder; pick a new one")
    store.refuse_inside(final, "scratch store")
    final.parent.mkdir(parents=True, exist_ok=True)
    outputs.refuse_in_store(final, "scratch store")  # its parents as they now resolve
    outputs.clear_leftovers(final.parent)
    stage = outputs.staging_path(final.parent, final.name)
    stage.mkdir()
    return stage, final


def _publish(stage: Path, final: Path) -> None:
    """The rebuilt store renamed from its staging name to ``final`` (new, or an empty folder)."""
    try:
        os.replace(stage, final)
    except OSError as e:
        shutil.rmtree(stage, ignore_errors=True)
        raise InvalidData(f"could not keep the rebuilt store at {final}: {e.strerror or e} "
                          "(did something else fill it meanwhile?)") from None
