"""Every operation that makes a version or a policy, defined once: what its record holds, what it
was made from, how it is made again and which command makes it.

Each op is one entry of :data:`OPS`:

- ``Params``: a dataclass of exactly what the op's record holds (a version's ``op.params``, a
  policy card's recipe fields), importing no torch; ``Params.of(record)`` reads it, keys it does
  not name kept in ``extra``, and ``params.record()`` gives the same dict back;
- ``inputs(rec)``: the recorded ids it was made from, in the order ``run`` takes them;
- ``run(replay, rec, params, inputs)``: the op again, on the rebuilt inputs, with the recorded
  parameters (:class:`irpo_train.replay.rebuild.Rebuilder` is the replay);
- ``command(store, entry, name, task)``: the ``irpo-data`` command that made it;
- ``summary``: the parameters that ``log`` shows on one line.

``reproduce`` replays ``OPS[rec.op].run(...)`` for each node, parents first; the report's
"commands that make it again" and ``log`` read the same entries, so none can drift from another.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from irpo_data.base.errors import InvalidData
from irpo_data.interop.sources import check_source
from irpo_train.base.shell import command
from irpo_train.replay.recorded import select_goals

if TYPE_CHECKING:
    from irpo_train.replay.recorded import Recorded

Rebuilder = Any
"""The replay an op's ``run`` is handed (:class:`irpo_train.replay.rebuild.Rebuilder`: the scratch
store, the ids rebuilt so far, the names to give, the progress bars)."""


class _Absent:
    def __repr__(self) -> str:
        return "(absent)"


ABSENT: Any = _Absent()
"""A field the record does not have (told apart from a null)."""


@dataclass(frozen=True)
class Params:
    """What an op's record holds: the fields a subclass names, the rest in ``extra``."""

    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, record: dict[str, Any]) -> Params:
        names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        missing = [f.name for f in dataclasses.fields(cls) if f.name in names
                   and f.default is dataclasses.MISSING and f.name not in record]
        if missing:
            raise InvalidData(f"its record lacks {', '.join(missing)}")
        known = {k: v for k, v in record.items() if k in names}
        return cls(**known, extra={k: v for k, v in record.items() if k not in names})

    def record(self) -> dict[str, Any]:
        """The record these parameters were read from (absent fields left out)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name != "extra" and getattr(self, f.name) is not ABSENT}
        return out | self.extra

    def get(self, name: str, default: Any = None) -> Any:
        value = getattr(self, name, ABSENT)
        return default if value is ABSENT else value


def _opt() -> Any:
    return dataclasses.field(default=ABSENT)


class Op:
    """One operation (see the module's docstring)."""

    name: ClassVar[str]
    kind: ClassVar[str] = "version"
    Params: ClassVar[type[Params]] = Params
    summary: ClassVar[tuple[str, ...]] = ()
    takes: ClassVar[int] = 0
    """How many inputs a whole record of this op names."""

    def params(self, rec: Recorded) -> Params:
        return self.Params.of(rec.params)

    def inputs(self, rec: Recorded) -> list[str]:
        """The recorded ids it was made from, in the order :meth:`run` takes them."""
        return list(rec.record.get("parents") or [])

    def needs(self, rec: Recorded) -> int:
        """How many inputs ``rec`` must name (:attr:`takes`)."""
        return self.takes

    def check(self, rec: Recorded, hints: dict[str, Any]) -> None:
        """Refuse, before any work, a record this op cannot make again."""

    def run(self, replay: Rebuilder, rec: Recorded, params: Params, inputs: list[str]
            ) -> str | None:
        raise NotImplementedError

    def command(self, store, entry: dict[str, Any], name: str | None, task: str | None
                ) -> list[str]:
        return no_command(entry)

    def summarize(self, params: dict[str, Any]) -> str:
        """The parameters that say what it did, on one short line."""
        return " ".join(f"{k}={params[k]}" for k in self.summary if params.get(k) is not None)


OPS: dict[str, Op] = {}


def no_command(entry: dict[str, Any]) -> list[str]:
    """What the report prints where no command makes a node."""
    return [f"# no command makes this op ({entry.get('op')}); its recorded parameters: "
            f"{entry.get('params') or {}}"]


def register(cls: type[Op]) -> type[Op]:
    OPS[cls.name] = cls()
    return cls


def op_of(rec: Recorded) -> Op:
    """The entry of ``rec``'s op, or one line saying it has no recipe."""
    entry = OPS.get(rec.op)
    if entry is None or entry.kind != rec.kind:
        raise InvalidData(f"{rec.kind} {rec.label} was made by {rec.op!r}, which has no "
                          "recipe to rebuild it")
    return entry


def check_rebuildable(rec: Recorded, hints: dict[str, Any]) -> None:
    """Refuse, before any work, a node that cannot be rebuilt: an op without an entry here, a
    record that names fewer inputs than its op takes, and what the op's own check refuses (an
    import whose source is missing or changed, a PPO card that does not say how its checkpoint
    was selected)."""
    op = op_of(rec)
    wanted, have = op.needs(rec), len(op.inputs(rec))
    if have < wanted:
        raise InvalidData(f"{rec.kind} {rec.label} ({rec.op}) names {have} of the "
                          f"{wanted} inputs its op takes; it cannot be rebuilt")
    op.check(rec, hints)


def summary(op: str | None, params: dict[str, Any]) -> str:
    """``log``'s line for a node of ``op`` (a damaged or missing node: its problem)."""
    if "problem" in params:
        return f"problem={params['problem']}"
    entry = OPS.get(op or "")
    return entry.summarize(params) if entry is not None else ""


# -- versions --------------------------------------------------------------------------------


@register
class Import(Op):
    name = "import"
    summary = ("format", "dataset")

    @dataclass(frozen=True)
    class Params(Params):
        format: str = "minari"
        dataset: str = _opt()
        file: str = _opt()
        folder: str = _opt()
        checksum: str = _opt()
        task_inferred: bool = _opt()
        task_derived: bool = _opt()

        @property
        def source(self) -> str:
            return {"d4rl": self.file, "parquet": self.folder}.get(self.format, self.dataset)

    def check(self, rec: Recorded, hints: dict[str, Any]) -> None:
        check_source(rec.params, f"version {rec.label}")

    def _task_found(self, p: Import.Params) -> bool:
        """Whether the import found (or derived) its task itself rather than being told it."""
        return p.get("task_inferred") is not None or bool(p.get("task_derived"))

    def run(self, replay, rec, p, inputs):
        from irpo_data.interop import d4rl, minari, parquet

        task, name = rec.record.get("task"), replay.free_name(rec)
        if p.format == "d4rl":
            return d4rl.import_d4rl(replay.scratch, p.file, task=task, name=name,
                                    allow_nan=True).id
        if p.format == "parquet":
            return parquet.import_parquet(replay.scratch, p.folder, task=task, name=name,
                                          allow_nan=True).id
        return minari.import_minari(replay.scratch, p.dataset,
                                    task=None if self._task_found(p) else task, name=name,
                                    allow_nan=True).id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        if p.format not in ("d4rl", "minari", "parquet"):
            return super().command(store, entry, name, task)
        return [command("import", p.format, p.source,
                        "--task", None if self._task_found(p) else task, "--name", name)]


@register
class Rollout(Op):
    name = "rollout"
    summary = ("goals", "tried", "succeeded")

    @dataclass(frozen=True)
    class Params(Params):
        actor: str = "policy"
        actor_ref: str = "demonstrator:pid"
        goals: str = "grid"
        seed: int = 0
        keep: str = "successful"
        max_steps: int | None = _opt()
        order_seed: int | None = _opt()

    def needs(self, rec):
        return 1 if rec.params.get("actor") == "policy" else 0

    def run(self, replay, rec, p, inputs):
        from irpo_train.rollouts.rollout import ActorSpec, record
        from irpo_train.task.task import Task

        if p.actor == "demonstrator":
            ref = str(p.actor_ref).partition(":")[2]
            spec, parents = ActorSpec("demonstrator", ref, f"demonstrator:{ref}"), []
        else:
            policy = replay.scratch.policies.get(inputs[0])
            spec = ActorSpec("policy", str(policy.folder), f"policy:{policy.id}")
            parents = [policy.id]
        task = Task.of(rec.record["task"])  # resolved once: the bar and the rollout take it
        goals = task.goal_set(replay.goals(p.goals), p.seed, replay.scratch)
        with replay.reporter.rollout(f"{rec.op} {rec.label}", len(goals), task) as bar:
            version, _ = record(replay.scratch, task, spec, goals, seed=p.seed, keep=p.keep,
                                workers=replay.workers, name=replay.free_name(rec),
                                parents=parents, op=rec.op, progress=bar,
                                like=rec.record.get("schema"), max_steps=p.get("max_steps"),
                                order_seed=p.get("order_seed"))
        return None if version is None else version.id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        if p.actor not in ("demonstrator", "policy"):
            return super().command(store, entry, name, task)
        ref = str(p.actor_ref).split(":")[-1]
        who = (["demos", "--task", task, "--demonstrator", ref] if p.actor == "demonstrator"
               else ["rollout", "--policy", ref])
        return [command(*who, "--goals", p.goals, "--keep", p.keep, "--seed", p.seed,
                        "--name", name)]


@register
class Demos(Rollout):
    name = "demos"


@register
class Play(Op):
    name = "play"
    summary = ("tried",)

    @dataclass(frozen=True)
    class Params(Params):
        episodes: int = 0
        seconds: float = 0.0
        seed: int = 0

    def run(self, replay, rec, p, inputs):
        from irpo_train.rollouts.rollout import record_play

        version, _ = record_play(replay.scratch, rec.record["task"], p.episodes, p.seconds,
                                 seed=p.seed, workers=replay.workers,
                                 name=replay.free_name(rec))
        return None if version is None else version.id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        return [command("rollout", "--actor", "play", "--task", task, "--episodes", p.episodes,
                        "--seconds", p.seconds, "--seed", p.seed, "--name", name)]


@register
class Relabel(Op):
    name = "relabel"
    takes = 1

    @dataclass(frozen=True)
    class Params(Params):
        play: str = _opt()

    def run(self, replay, rec, p, inputs):
        from irpo_data.ops.relabel import relabel

        version, _ = relabel(replay.scratch, inputs[0], task=rec.record["task"],
                             name=replay.free_name(rec))
        return None if version is None else version.id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        return [command("relabel", p.get("play"), "--task", task, "--name", name)]


@register
class Boost(Op):
    name = "boost"
    summary = ("f", "key", "added", "replaced", "kept")
    takes = 2

    @dataclass(frozen=True)
    class Params(Params):
        base: str = _opt()
        new: str = _opt()
        f: str | None = None
        key: str | None = None

    def inputs(self, rec):
        return list(rec.record.get("parents") or [])[:2]

    def run(self, replay, rec, p, inputs):
        from irpo_data.ops.boost import boost

        base, new = inputs
        return boost(replay.scratch, base, new, f=p.f, key=p.key, name=replay.free_name(rec)).id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        return [command("boost", p.get("base"), p.get("new"), "--f", p.f, "--key", p.key,
                        "--name", name)]


@register
class Filter(Op):
    name = "filter"
    summary = ("kept",)
    takes = 1

    @dataclass(frozen=True)
    class Params(Params):
        where: str = _opt()
        source: str = _opt()
        order_by: str | None = None
        limit: int | None = None

    def run(self, replay, rec, p, inputs):
        from irpo_data.ops.filter import filter_version

        if p.where is ABSENT:
            raise InvalidData("its record lacks where")
        return filter_version(replay.scratch, inputs[0], p.where, order_by=p.order_by,
                              limit=p.limit, name=replay.free_name(rec)).id

    def command(self, store, entry, name, task):
        p = self.Params.of(entry.get("params") or {})
        return [command("filter", p.get("source"), "--where", p.get("where"),
                        "--order-by", p.order_by, "--limit", p.limit, "--name", name)]


# -- policies --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PolicyParams(Params):
    """What every policy card records of its recipe."""

    task: str = _opt()
    hyperparameters: dict = dataclasses.field(default_factory=dict)
    seed: int | None = _opt()


class PolicyOp(Op):
    kind = "policy"
    summary = ("kl_coef", "kl_schedule", "total_timesteps", "epochs")
    made_from: ClassVar[str]
    """The card field that names the policy's one input."""

    def params(self, rec):
        return self.Params.of(rec.record)

    takes = 1

    def inputs(self, rec):
        return [i for i in [rec.record.get(self.made_from)] if i]


@register
class BC(PolicyOp):
    name = "bc"
    made_from = "dataset"

    @dataclass(frozen=True)
    class Params(PolicyParams):
        dataset: str = _opt()

    def run(self, replay, rec, p, inputs):
        from irpo_train.loop.train import train_bc_on
        from irpo_train.task.bc_config import SETTINGS_BEFORE

        hyper = {**SETTINGS_BEFORE, **p.hyperparameters}  # absent: what the run did
        return train_bc_on(replay.scratch, inputs[0], p.task, name=replay.free_name(rec),
                           reporter=replay.reporter,
                           untrained=hyper.get("epochs") == 0,  # as recorded
                           **hyper).id

    def command(self, store, entry, name, task):
        p = self.Params.of(store.policies.get(entry["id"]).card)
        hp = p.hyperparameters
        return [command("train", "bc", "--dataset", p.get("dataset"), "--task", task,
                        "--epochs", hp.get("epochs"), "--seed", p.get("seed", hp.get("seed")),
                        "--name", name)]


@register
class KLPPO(PolicyOp):
    name = "kl_ppo"
    made_from = "init"

    @dataclass(frozen=True)
    class Params(PolicyParams):
        init: str = _opt()
        preset: str | None = None
        train_goals: str | None = None
        selection: dict | None = None
        log: list | None = _opt()
        value_from: str | None = _opt()

        @property
        def rank(self) -> str | None:
            """What checkpoint selection ranked by (None: no selection)."""
            selection = self.selection or {}
            return selection.get("rank") if selection.get("every") else None

    def inputs(self, rec):
        """π^0, then the policy V(s) started from where the card names one."""
        return [*super().inputs(rec), *[i for i in [rec.record.get("value_from")] if i]]

    def check(self, rec, hints):
        if select_goals(rec, hints) is False:
            raise InvalidData(f"policy {rec.label}: its card does not record the goals that "
                              "selected its checkpoint (cards before select_goals was recorded); "
                              "reproduce the run that trained it instead")

    def run(self, replay, rec, p, inputs):
        from irpo_train.loop.train import train_ppo_from
        from irpo_train.task.ppo_config import SETTINGS_BEFORE

        hyper = dict(p.hyperparameters)
        for setting, before in SETTINGS_BEFORE.items():  # absent: the card predates it, and
            hyper.setdefault(setting, before)  # the preset's value is not what the run did
        preset = hyper.pop("preset", p.preset)
        selection = p.selection or {}
        select = select_goals(rec, replay.hints)
        folder = replay.scratch.root / "checkpoints" / f"rebuild-{rec.id[:16]}"
        return train_ppo_from(replay.scratch, inputs[0], p.task, name=replay.free_name(rec),
                              preset=preset, train_goals=p.train_goals,
                              select_every=int(selection.get("every", 0)) if select else 0,
                              select_goals=select or "sample:128",
                              select_seed=selection.get("seed"),
                              select_by=p.rank if select else None, checkpoint_dir=folder,
                              callback=replay.reporter.ppo(f"PPO {rec.label}"),
                              value_from=inputs[1] if p.get("value_from") else None,
                              log=log_of(rec.record), **hyper).id

    def command(self, store, entry, name, task):
        p = self.Params.of(store.policies.get(entry["id"]).card)
        hp, selection = p.hyperparameters, p.selection or {}
        lines = [command("train", "ppo", "--init", p.get("init"), "--task", task,
                         "--preset", p.preset, "--lambda", hp.get("kl_coef"),
                         "--kl-reduction", hp.get("kl_reduction"),
                         "--kl-schedule", hp.get("kl_schedule"),
                         "--steps", hp.get("total_timesteps"),
                         "--value-warmup", hp.get("value_warmup_steps"),
                         "--lr", hp.get("learning_rate"), "--envs", hp.get("n_envs"),
                         "--env-processes", hp.get("env_processes"),
                         "--train-goals", p.train_goals,
                         "--select-every", selection.get("every", 0),
                         "--select-goals", selection.get("select_goals"),
                         "--select-by", p.rank,
                         "--log-std-floor", hp.get("log_std_floor"),
                         "--value-from", p.get("value_from"),
                         "--seed", p.get("seed", hp.get("seed")), "--name", name)]
        if selection and not selection.get("select_goals"):  # a card from before it was kept
            lines.append("# the checkpoints were scored on goals the card does not spell out: "
                         "pass the same --select-goals")
        return lines


def log_of(card: dict[str, Any]) -> str | None:
    """The ``log`` a PPO card was trained with: recorded, else read off its log's files."""
    if card.get("log"):
        return ",".join(card["log"])
    files = card.get("files") or {}
    formats = [f for f, present in (("csv", "progress.csv" in files),
                                    ("json", "progress.json" in files),
                                    ("tensorboard", any(n.startswith("events.out.tfevents")
                                                        for n in files))) if present]
    return ",".join(formats) or None
