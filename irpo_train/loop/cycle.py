"""Algorithm 1 of the paper as recorded, resumable steps::

    D_0 <- D_E
    for k in 1..K:
        pi_k^0 <- BC on D_{k-1}                                  step "bc"
        pi_k*  <- PPO from pi_k^0, reward r - λ_k log(pi/pi_k^0)  step "ppo"
        D'_k   <- roll out pi_k* over the goals, successful only  step "rollout"
        D_k    <- D_{k-1} ↑_f D'_k                                step "boost"
    (plus "eval_bc" and "eval_ppo": the two policies' success, return and length)

The run file ``runs/<run>.json`` lists each finished step with what it wrote. Every artifact is
named after its run and step (``run-1-pi2_0``, ``run-1-D2``), so a step that committed but was
killed before the run file was updated is found by name on resume and used as it is; a step
killed before its commit left nothing named, and is redone from its inputs.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NotFound, RunNotFound, SchemaMismatch, StoreLocked
from irpo_data.core.manifest import now
from irpo_data.core.records import run_problem
from irpo_data.core.refs import check_run_id, next_run_id, run_ids
from irpo_data.core.storage.base import AlreadyExists
from irpo_train.base.progress import Reporter
from irpo_train.loop.train import evaluate_policy, train_bc_on, train_ppo_from
from irpo_train.rollouts.rollout import ActorSpec, record_evaluated
from irpo_train.task.cycle_config import CycleConfig, CyclePlan
from irpo_train.task.task import GoalSet

STEP_KINDS = ("bc", "ppo", "eval_bc", "eval_ppo", "rollout", "boost")


Notify = Callable[[str], None]


def quickstart_config() -> CycleConfig:
    """The README's main job: Reach, 3 iterations over 200 sampled goals, the ``authors``
    preset (8 envs on 2 processes, reward normalisation, a separate warm-up) at small budgets
    (64k PPO steps per iteration: at 32k PPO found no checkpoint better than π_k^0 in any
    iteration; docs/reproductions.md gives the run's figures and time). PPO trains on the
    cycle's 200 cells and keeps its best checkpoint on them, by success (mean return on ties:
    the README promises that no π_k* succeeds less often than its π_k^0; by return, a
    checkpoint that returns more can succeed less); BC runs 200 epochs (on ~5k steps, the
    card's 10 leave σ near its initial value, and the noisy policy then never reaches a 1 cm
    goal in training); the lr is 2e-5 (docs/reproductions.md says what 1e-4 did)."""
    return CycleConfig(task="reach", iterations=3, goals="sample:200", preset="authors",
                       total_timesteps=65_536, value_warmup_steps=8_192, learning_rate=2e-5,
                       kl_coef=[0.1], bc_epochs=200, select_every=16_384,
                       select_goals="cycle", select_by="success", workers=2)


def new_run(store, config: CycleConfig, plan: CyclePlan | None = None) -> str:
    """Create ``runs/run-N.json`` for ``config``; returns the run id. ``plan``: the config's
    :meth:`~irpo_train.task.cycle_config.CycleConfig.check`, when the caller holds it."""
    task = (plan or config.check()).task
    store.check_writable()
    # the card's code is checked before the run is recorded (a refusal leaves no run behind)
    task.check_code(demonstrator="pid" if config.start is None else None)
    if config.start is None:
        if not task.card.demonstrators:
            raise InvalidData(f"task {config.task!r} has no demonstrator: pass --from VERSION "
                              "(its D_E, imported from D4RL or Minari)")
    config.f = config.f or task.card.default_f
    if config.start is not None:
        v = store.get(config.start)
        if v.task != config.task:
            raise SchemaMismatch(f"--from {config.start} is of task {v.task!r}, "
                                 f"not {config.task!r}")
        config.start = v.id
    folder = store.root / "runs"
    folder.mkdir(exist_ok=True)
    with fsutil.file_lock(store.root / "lock"):
        return _new_run(store, {"config": asdict(config), "status": "running", "created": now(),
                                "steps": []})


def _new_run(store, record: dict[str, Any]) -> str:
    """Record the next ``run-N``; on object storage ``runs/run-N.json`` is created there
    create-only, and a number that another writer took is followed by the next free one."""
    while True:
        run_id = next_run_id(store.root / "runs")
        try:
            _write(store, {"id": run_id, **record}, new=True)
            return run_id
        except AlreadyExists:
            store.remote.pull(["runs/"], locked=True)  # its record replaces ours in the cache


def load_run(store, run_id: str) -> dict[str, Any]:
    """The record of ``run_id`` (an id or a tag), its config checked; a damaged one is refused
    in one line."""
    return _load_run(store, run_id)[0]


def _load_run(store, run_id: str, plan: CyclePlan | None = None
              ) -> tuple[dict[str, Any], CyclePlan]:
    """The run's record and its checked config's plan (``plan`` itself when it is of the
    config the record holds: checked already)."""
    known = run_ids(store.root / "runs")
    with contextlib.suppress(RunNotFound):
        run_id = store.resolve_run(run_id)  # a run's tag names it too
    path = store.root / "runs" / f"{check_run_id(run_id, known)}.json"
    if not path.is_file() or path.is_symlink():
        raise RunNotFound(f"no run {run_id!r}; known runs: {', '.join(known) or 'none'}")
    try:
        run = fsutil.parse_json(path.read_bytes())
    except (OSError, ValueError, UnicodeDecodeError):
        run = None
    why = "not JSON" if run is None else run_problem(run, run_id)
    if why is None:
        try:  # every key known, every value of its type
            config = CycleConfig.from_record(run["config"])
            plan = plan if plan is not None and plan.config == config else config.check()
        except (TypeError, ValueError, KeyError, AttributeError, InvalidData) as e:
            why = f"its config does not load ({str(e).splitlines()[0][:120] if str(e) else e})"
    if why is not None:
        raise InvalidData(f"runs/{run_id}.json is damaged ({why}); it cannot be read or resumed")
    return run, plan


def _write(store, run: dict[str, Any], new: bool = False) -> None:
    """The run's record, in the store (on object storage: created there, or replaced only if no
    other writer changed it since this process read it)."""
    path = store.root / "runs" / f"{run['id']}.json"
    fsutil.write_atomic(path, json.dumps(run, indent=2, default=str).encode())
    if getattr(store, "remote", None) is not None:
        store.remote.put_record(f"runs/{run['id']}.json", path, create=new)


def resume(store, run_id: str, notify: Notify | None = None,
           progress: Reporter | None = None, plan: CyclePlan | None = None) -> dict[str, Any]:
    """Run (or continue) ``run_id`` to its end; finished steps are skipped. ``plan``: the
    run's checked config, when the caller has just made it (:func:`new_run`); else the run's
    record is checked here.

    One process at a time: a second ``resume`` of the same run is refused in one line naming
    the process that holds it (two would each redo the unfinished step)."""
    if plan is None:
        plan = _load_run(store, run_id)[1]  # an unknown run is named before any lock file
    path = store.root / "runs" / f"{run_id}.lock"
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(fsutil.file_lock(path, timeout=0))
        except StoreLocked:
            raise StoreLocked(f"run {run_id} is being run by another process"
                              f"{fsutil.lock_holders(path)}; wait for it or stop it first"
                              ) from None
        return _resume_locked(store, run_id, plan, notify, progress)


def _resume_locked(store, run_id: str, plan: CyclePlan, notify: Notify | None,
                   progress: Reporter | None) -> dict[str, Any]:
    run, plan = _load_run(store, run_id, plan)  # read again under the lock
    if run["status"] == "finished":
        raise InvalidData(f"run {run_id} is finished; start a new one with `irpo-data cycle`")
    notify = notify or (lambda message: None)
    runner = _Runner(store, run, plan, notify, progress or Reporter())
    runner.run()
    run["status"] = "finished"
    _write(store, run)
    return run


def run_cycle(store, config: CycleConfig, notify: Notify | None = None,
              progress: Reporter | None = None) -> dict[str, Any]:
    """A new run of ``config`` (:func:`new_run`), run to its end (:func:`resume`); the config is
    checked, and its task and goals resolved, once."""
    plan = config.check()
    return resume(store, new_run(store, config, plan), notify, progress, plan)


class _Runner:
    def __init__(self, store, run, plan: CyclePlan, notify: Notify, progress: Reporter):
        self.store, self.run_file, self.config = store, run, plan.config
        self.task, self.goals = plan.task, plan.goals  # resolved once, passed to every step
        self.select = plan.select
        self.notify, self.progress = notify, progress
        self.done = {(s["iteration"], s["kind"]): s for s in run["steps"]}
        self.scored: dict[int, tuple[dict[str, Any] | None, Any]] = {}
        """Per iteration, what PPO's checkpoint selection ran on the cycle's goals (this
        process only): π_k^0's metrics and the kept checkpoint's episodes (or None)."""

    def name(self, k: int, kind: str) -> str:
        labels = {"bc": f"pi{k}_0", "ppo": f"pi{k}_star", "rollout": f"R{k}", "boost": f"D{k}",
                  "demos": "D0"}
        return f"{self.run_file['id']}-{labels[kind]}"

    def step(self, k: int, kind: str, make: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        """A finished step's record, or run ``make`` and record it."""
        if (k, kind) in self.done:
            return self.done[(k, kind)]
        self.notify(f"iteration {k}: {kind}")
        record = {"iteration": k, "kind": kind, **make()}
        self.run_file["steps"].append(record)
        self.done[(k, kind)] = record
        _write(self.store, self.run_file)
        return record

    def existing_version(self, name: str) -> str | None:
        try:
            return self.store.get(name).id
        except NotFound:
            return None

    def existing_policy(self, name: str) -> str | None:
        try:
            return self.store.policies.get(name).id
        except NotFound:
            return None

    def run(self) -> None:
        c = self.config
        dataset = self.step(0, "demos", self.demos)["output"] if c.start is None else c.start
        for k in range(1, c.iterations + 1):
            bc = self.step(k, "bc", lambda k=k, d=dataset: self.bc(k, d))["output"]
            ppo = self.step(k, "ppo", lambda k=k, p=bc: self.ppo(k, p))["output"]
            self.step(k, "eval_bc", lambda k=k, p=bc: self.evaluate_start(k, p))
            rolled = self.step(k, "rollout", lambda k=k, p=ppo, d=dataset:
                               self.rollout(k, p, d))
            if c.rollout_goals == "cycle" and c.rollout_steps is None:
                self.step(k, "eval_ppo", lambda r=rolled: {"policy": r["policy"],
                                                           "metrics": r["metrics"],
                                                           "episodes_of": "rollout"})
            else:
                self.step(k, "eval_ppo", lambda k=k, p=ppo: self.evaluate(p, f"eval_ppo {k}"))
            rolled = rolled["output"]
            dataset = self.step(k, "boost", lambda k=k, d=dataset, r=rolled:
                                self.boost(k, d, r))["output"]

    # -- the steps: each returns what the run file records ----------------------------------

    def demos(self) -> dict[str, Any]:
        from irpo_train.rollouts.rollout import ActorSpec, record

        name = self.name(0, "demos")
        found = self.existing_version(name)
        if found:
            return {"output": found, "name": name}
        c = self.config
        spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
        with self.progress.rollout("demos", len(self.goals), self.task) as bar:
            version, stats = record(self.store, self.task, spec, self.goals, seed=c.seed,
                                    workers=c.workers, name=name, op="demos", progress=bar,
                                    executor=c.executor)
        if version is None:
            raise InvalidData("the demonstrator succeeded on no goal: D_0 would be empty")
        return {"output": version.id, "name": name, "tried": stats.tried,
                "succeeded": stats.succeeded}

    def bc(self, k: int, dataset: str) -> dict[str, Any]:
        name = self.name(k, "bc")
        found = self.existing_policy(name)
        if found is None:
            found = train_bc_on(self.store, dataset, self.task, name=name,
                                epochs=self.config.bc_epochs, seed=self.config.seed + k,
                                device=self.config.device, reporter=self.progress).id
        return {"output": found, "name": name, "dataset": dataset}

    def ppo(self, k: int, init: str) -> dict[str, Any]:
        name = self.name(k, "ppo")
        found = self.existing_policy(name)
        c = self.config
        if found is None:
            callback = self.progress.ppo(f"PPO {k}")
            folder = self.store.root / "runs" / f"{self.run_file['id']}.ckpt" / f"ppo-{k}"
            found = train_ppo_from(self.store, init, self.task, name=name, preset=c.preset,
                                   train_goals=self.train_goals(), select_every=c.select_every,
                                   select_goals=self.select,
                                   select_by=c.select_by,
                                   select_workers=c.workers, select_seed=c.seed,
                                   on_selection=lambda sel, k=k: self.keep_scores(k, sel),
                                   callback=callback, checkpoint_dir=folder,
                                   resume=(folder / "state.json").is_file(),
                                   notify=self.notify, executor=c.executor,
                                   value_from=self.value_from(k), **c.ppo_overrides(k)).id
        return {"output": found, "name": name, "init": init,
                "lambda": c.ppo_config(k, self.task).kl_coef}

    def value_from(self, k: int) -> str | None:
        """The policy whose V(s) iteration ``k``'s PPO starts from: π_{k-1}* when the cycle
        continues the critic (``ppo_start`` ``continue``), else none (a fresh V(s))."""
        if self.config.ppo_start != "continue" or k < 2:
            return None
        return self.done[(k - 1, "ppo")]["output"]

    def train_goals(self) -> GoalSet | None:
        """PPO's training goals: the cycle's cells, unless ``ppo_goals`` is ``env`` or the task
        has one goal. A sample is named by its keys: PPO would draw ``sample:N`` again with its
        own seed (the cycle's seed + k), other cells than the cycle's."""
        c = self.config
        if c.ppo_goals != "cycle" or self.task.grid is None:
            return None
        return self.goals.pinned()

    def evaluate(self, policy: str, step: str) -> dict[str, Any]:
        c = self.config
        with self.progress.rollout("eval", len(self.goals), self.task) as bar:
            result = evaluate_policy(self.store, policy, self.task, self.goals, seed=c.seed,
                                     workers=c.workers, progress=bar, run=self.run_file["id"],
                                     step=step)
        result.pop("goals")  # the run's config names them
        return {"policy": policy, "metrics": result}

    def keep_scores(self, k: int, selection) -> None:
        """Keep what PPO's selection ran, when it ran on the cycle's own goals in their order
        with the cycle's seed (deterministic actions, as the evaluations and rollouts)."""
        cells = [int(x) for x in self.goals.keys]
        if selection.seed == self.config.seed and [int(x) for x in selection.keys] == cells:
            self.scored[k] = (selection.start_metrics, selection.best_rollout())

    def evaluate_start(self, k: int, policy: str) -> dict[str, Any]:
        """π_k^0's evaluation on the cycle's goals. PPO's selection scored π_k^0 first, on the
        same goals: when that score is at hand (this process ran the PPO step and the warm-up
        left π_k^0's actor as it was), it is this evaluation, recorded as such, and the
        episodes are not run again."""
        c = self.config
        metrics = self.scored.get(k, (None, None))[0]
        if metrics is None:
            return self.evaluate(policy, f"eval_bc {k}")
        self.store.record_eval(policy=policy, task=c.task, goals=c.goals, seed=c.seed,
                               metrics=metrics, run=self.run_file["id"], step=f"eval_bc {k}")
        return {"policy": policy, "metrics": metrics | {"policy": policy, "task": c.task},
                "episodes_of": "selection"}

    def rollout_goals(self, k: int, dataset: str) -> GoalSet:
        """The goals of D'_k: the cycle's, a goal set of D_{k-1} (:mod:`irpo_data.ops.goalsets`),
        or goals of their own (``sample:N`` drawn anew each iteration, with seed + k)."""
        c = self.config
        if c.rollout_goals == "cycle":
            return self.goals
        if c.rollout_goals.startswith(("uncovered", "worst:")):  # uncovered[:N], worst:N
            return self.task.goal_set(f"{c.rollout_goals}:{dataset}", c.seed, self.store)
        return self.task.goal_set(c.rollout_goals, c.seed + k).pinned()  # grid, keys, sample

    def rollout(self, k: int, policy: str, dataset: str) -> dict[str, Any]:
        """D'_k and (on the cycle's goals) the evaluation of π_k*, from one deterministic pass
        over the goals."""
        name = self.name(k, "rollout")
        found = self.existing_version(name)
        c = self.config
        goals = self.rollout_goals(k, dataset)
        if found:  # committed, then killed before the run file was written: evaluate again
            return {"output": found, "name": name, "policy": policy,
                    "metrics": self.evaluate(policy, f"eval_ppo {k}")["metrics"]}
        rec = self.store.policies.get(policy)
        spec = ActorSpec("policy", str(rec.folder), f"policy:{rec.id}")
        # single-goal tasks report no success: their D'_k is every episode, boosted by return
        keep = "successful" if self.task.grid is not None else "all"
        # the kept checkpoint's episodes on the cycle's goals are this rollout's, when at hand
        on_cycle = goals is self.goals and c.rollout_steps is None
        ran = self.scored.get(k, (None, None))[1] if on_cycle else None
        with self.progress.rollout(f"rollout {k}", len(goals), self.task) as bar:
            version, stats, metrics = record_evaluated(
                self.store, self.task, spec, goals, seed=c.seed, workers=c.workers, name=name,
                parents=[rec.id], keep=keep, progress=bar, executor=c.executor,
                like=self.store.get(dataset).spec, max_steps=c.rollout_steps,
                order_seed=c.seed + k, ran=ran)
        if on_cycle:  # else eval_ppo evaluates apart
            self.store.record_eval(policy=rec.id, task=c.task, goals=c.goals, seed=c.seed,
                                   metrics=metrics, run=self.run_file["id"],
                                   step=f"eval_ppo {k}")
        metrics |= {"policy": rec.id, "task": c.task}
        return {"output": version.id if version else None, "name": name, "policy": policy,
                "tried": stats.tried, "succeeded": stats.succeeded, "env_steps": stats.steps,
                "metrics": metrics, **({"episodes_of": "selection"} if ran else {})}

    def boost(self, k: int, dataset: str, rolled: str | None) -> dict[str, Any]:
        name = self.name(k, "boost")
        if rolled is None:  # D'_k is empty: D_k = D_{k-1}
            return {"output": dataset, "name": None, "base": dataset, "new": None}
        found = self.existing_version(name)
        if found is None:
            found = self.store.boost(dataset, rolled, f=self.config.f, name=name).id
        return {"output": found, "name": name, "base": dataset, "new": rolled}
