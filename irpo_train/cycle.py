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
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NotFound, RunNotFound, SchemaMismatch
from irpo_data.core.refs import check_run_id, next_run_id, run_ids
from irpo_train.progress import Reporter
from irpo_train.task import Task, keys_goals

STEP_KINDS = ("bc", "ppo", "eval_bc", "eval_ppo", "rollout", "boost")
PPO_STARTS = ("restart", "continue")
"""How iteration k ≥ 2's PPO starts V(s) (:attr:`CycleConfig.ppo_start`)."""


RENAMED = {"lambdas": "kl_coef", "ppo_steps": "total_timesteps",
           "value_warmup": "value_warmup_steps", "ppo_lr": "learning_rate"}
"""A cycle's old field names -> today's (KLPPOConfig's and the cards')."""


@dataclass
class CycleConfig:
    """Arguments of a cycle. Budgets default to small values; the paper's are in the cards."""

    task: str = "reach"
    """Task card."""
    iterations: int = 3
    """K, the number of IRPO iterations."""
    start: str | None = None
    """D_0: a version (name, id or prefix); None runs the task's demonstrator first."""
    f: str | None = None
    """Indicator of boost (default: the task card's)."""
    kl_coef: list[float] | None = None
    """λ_k (KLPPOConfig.kl_coef) per iteration; one value applies to all, else one per
    iteration; None: the preset's λ at every iteration."""
    preset: str | None = None
    """The task card's PPO preset (``paper``, ``authors``, ``tuned``; None: the card's
    default)."""
    total_timesteps: int = 20_000
    """Env steps of each PPO run (``total_timesteps``; the warm-up is included only when the
    preset's warm-up is ``inside``)."""
    value_warmup_steps: int | None = 2_048
    """Value warm-up env steps of each PPO run, small like the PPO budget; a full-size run
    passes its preset's (reach tuned: 50,000; attitude tuned: 100,000), or None for it."""
    learning_rate: float | None = None
    """PPO learning rate (None: the preset's)."""
    envs: int | None = None
    """Parallel PPO environments (None: the preset's)."""
    env_processes: int | None = None
    """Processes that step them (None: the preset's)."""
    ppo_goals: str = "cycle"
    """Where PPO's training episodes take their goals: ``cycle`` (the cells of ``goals``, which
    the cycle also evaluates and rolls out on) or ``env`` (the env's own distribution)."""
    checkpoint_every: int | None = None
    """Env steps between a PPO run's checkpoints (None: the preset's; 0: none): an interrupted
    run resumes inside its PPO step."""
    select_every: int = 8192
    """> 0: π_k* is PPO's best checkpoint, scored every this many env steps on
    ``select_goals`` (as the authors' EvalCallback, every 8192 steps), π_k^0 the first
    candidate, so π_k* is never worse than π_k^0 on those goals; 0: π_k* is the last."""
    select_goals: str = "cycle"
    """Goals that score the checkpoints; ``cycle``: the cycle's own goals (the cells PPO trains
    on when ``ppo_goals`` is ``cycle``, and that the cycle evaluates)."""
    select_by: str | None = None
    """What selection ranks the checkpoints by: ``return`` (success rate on ties) or
    ``success`` (mean return on ties). None: the task card's choice, ``select_by`` of its PPO
    table (attitude: success, as the authors' callback; the other tasks: return)."""
    log_std_floor: float | None = None
    """None: each PPO starts with π_k^0's σ (the paper). A number: PPO first raises the median
    of π's log σ parameters to at least this (π_ref keeps BC's σ), see ``raise_log_std``."""
    ppo_start: str = "restart"
    """How the PPO of iteration k ≥ 2 starts its critic: ``restart`` (the paper: V(s) afresh,
    as at k = 1) or ``continue`` (V(s) from π_{k-1}*, what the last iteration learned). The
    actor and π_ref are π_k^0 either way."""
    bc_epochs: int | None = None
    """BC epochs (default: the task card's)."""
    goals: str = "sample:256"
    """Goals of the demonstrator, the rollouts and the evaluations."""
    rollout_goals: str = "cycle"
    """Goals of each iteration's rollout D'_k: ``cycle`` (the cycle's goals), ``uncovered``
    (the cells D_{k-1} has no demo for; ``uncovered:N``: N of them), ``worst:N`` (its N covered
    cells of lowest f), or any goals (``grid``, ``keys:…``, ``sample:N`` drawn anew each
    iteration). With any but ``cycle``, π_k* is evaluated apart, on the cycle's goals."""
    rollout_steps: int | None = None
    """Env-step budget of each rollout D'_k: its goals are tried in an order shuffled with
    seed + k until this many env steps are spent (the last episode may cross it); π_k* is then
    evaluated apart, on the cycle's goals. None: every rollout goal is tried."""
    workers: int = 1
    """Environment processes for rollouts, evaluations and PPO's checkpoint scores."""
    seed: int = 0
    """Seeds goal sampling, episodes and trainers."""
    device: str = "cpu"
    """Torch device of the trainers."""
    executor: str = "local"
    """Where rollouts and PPO's env groups run: ``local`` processes, or ``ray`` (rollouts as
    Ray tasks, each env group an actor; a local Ray, or the cluster ``RAY_ADDRESS`` names)."""

    @classmethod
    def from_record(cls, values: dict[str, Any]) -> CycleConfig:
        """A run file's config; runs written before the names were those of KLPPOConfig
        (``lambdas``, ``ppo_steps``, ``value_warmup``, ``ppo_lr``) read the same."""
        values = {RENAMED.get(k, k): v for k, v in values.items()}
        return cls(**values)

    def select_keys(self, task: Task) -> str:
        """``select_goals`` as PPO's selection takes it: ``cycle`` becomes the cycle's cells, at
        most :data:`SELECT_GOALS_MAX` of them (a sample seeded by the cycle's seed)."""
        if self.select_goals != "cycle":
            return self.select_goals
        if task.grid is None:  # one goal: its episodes, as many as the cycle's
            return self.goals
        keys = np.asarray(task.goal_keys(self.goals, self.seed))
        if len(keys) > SELECT_GOALS_MAX:  # a seeded sample of them: scoring stays cheap
            keys = np.sort(np.random.default_rng(self.seed).choice(keys, SELECT_GOALS_MAX,
                                                                   replace=False))
        return keys_goals(keys)

    def ppo_overrides(self, k: int) -> dict[str, Any]:
        """This cycle's overrides of the preset's KL-PPO settings for iteration ``k``."""
        return {"kl_coef": self.lam(k), "total_timesteps": self.total_timesteps,
                "value_warmup_steps": self.value_warmup_steps,
                "learning_rate": self.learning_rate,
                "n_envs": self.envs, "env_processes": self.env_processes,
                "seed": self.seed + k, "checkpoint_every": self.checkpoint_every,
                "log_std_floor": self.log_std_floor, "device": self.device}

    def ppo_config(self, k: int, task: Task):
        """The KL-PPO settings of iteration ``k``: the preset with this cycle's overrides."""
        return task.ppo_config(self.preset, **self.ppo_overrides(k))

    def ppo_env_steps(self, k: int, task: Task) -> tuple[int, int]:
        """Iteration ``k``'s PPO in env steps: (value warm-up, all of ``learn()``), as its
        progress counts them (a ``separate`` warm-up comes on top of the PPO steps)."""
        from irpo_train.kl_ppo import learn_timesteps, warmup_timesteps

        ppo = self.ppo_config(k, task)
        rollout = ppo.n_steps * ppo.n_envs
        return (warmup_timesteps(ppo.value_warmup_steps, rollout),
                learn_timesteps(ppo.total_timesteps, ppo.value_warmup_steps, rollout,
                                ppo.warmup_mode))

    def lam(self, k: int) -> float | None:
        """λ_k as given (None: the preset's; :meth:`ppo_config` resolves it)."""
        if self.kl_coef is None:
            return None
        return self.kl_coef[0] if len(self.kl_coef) == 1 else self.kl_coef[k - 1]

    def check(self) -> Task:
        """Refuse bad settings before any work; returns the cycle's task."""
        if not isinstance(self.seed, int) or not 0 <= self.seed <= 2**31 - 1:
            raise InvalidData(f"--seed must be between 0 and {2**31 - 1}, got {self.seed}")
        if self.iterations < 1:
            raise InvalidData(f"--iterations must be at least 1, got {self.iterations}")
        if self.kl_coef is not None and len(self.kl_coef) not in (1, self.iterations):
            raise InvalidData(f"give one λ or one per iteration ({self.iterations}), "
                              f"got {len(self.kl_coef)}")
        if self.ppo_goals not in ("cycle", "env"):
            raise InvalidData(f"--ppo-goals must be cycle or env, not {self.ppo_goals!r}")
        if self.select_every < 0:
            raise InvalidData(f"--select-every must be >= 0, got {self.select_every}")
        if self.ppo_start not in PPO_STARTS:
            raise InvalidData(f"--ppo-start must be {' or '.join(PPO_STARTS)}, not "
                              f"{self.ppo_start!r}")
        if self.ppo_start == "continue" and self.iterations < 2:
            raise InvalidData("--ppo-start continue carries V(s) from one iteration to the "
                              "next: it needs --iterations 2 or more")
        from irpo_train.train import check_select_by

        check_select_by(self.select_by, self.select_every)
        if self.rollout_steps is not None and self.rollout_steps < 1:
            raise InvalidData(f"--rollout-steps must be at least 1, got {self.rollout_steps}")
        counted = {"worst:": 6, "uncovered:": 10}
        prefix = next((p for p in counted if self.rollout_goals.startswith(p)), None)
        if prefix and not (self.rollout_goals[counted[prefix]:].isdigit()
                           and int(self.rollout_goals[counted[prefix]:]) >= 1):
            raise InvalidData(f"--rollout-goals takes cycle, uncovered, uncovered:N, worst:N "
                              f"(N >= 1) or goals, not {self.rollout_goals!r}")
        from irpo_data.task.indicators import indicator_sql
        from irpo_train.kl_ppo import check_log_std_floor
        from irpo_train.rollout import EXECUTORS

        check_log_std_floor(self.log_std_floor)
        task = Task.of(self.task)
        bc = task.bc_config(epochs=self.bc_epochs, device=self.device)  # its net, its device
        if bc.epochs < 1:
            raise InvalidData(f"--bc-epochs must be at least 1 (0 trains nothing: π_k^0 would "
                              f"keep its initial weights), got {bc.epochs}")
        for k in range(1, self.iterations + 1):  # refuses bad PPO settings (a budget that is
            self.ppo_config(k, task)               # all warm-up, a λ_k that is not finite, …)
        if self.rollout_goals not in ("cycle", "uncovered") and not prefix:
            task.goal_keys(self.rollout_goals, self.seed)  # refuses bad goals now
        if self.rollout_goals != "cycle" and task.grid is None:
            raise InvalidData(f"--rollout-goals {self.rollout_goals} needs goal cells; task "
                              f"{self.task!r} has a single goal")
        task.goal_keys(self.goals, self.seed)
        if self.select_every:
            task.goal_keys(self.select_keys(task), self.seed)
        if self.f is not None:
            indicator_sql(self.f)
        if self.executor not in EXECUTORS:
            raise InvalidData(f"unknown executor {self.executor!r}; use {' or '.join(EXECUTORS)}")
        return task


Notify = Callable[[str], None]

SELECT_GOALS_MAX = 256
"""The most cells of the cycle's own that checkpoint selection scores (the rest: a sample)."""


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


def new_run(store, config: CycleConfig) -> str:
    """Create ``runs/run-N.json`` for ``config``; returns the run id."""
    from irpo_data.core.manifest import now

    task = config.check()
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
    from irpo_data.core.storage.base import AlreadyExists

    while True:
        run_id = next_run_id(store.root / "runs")
        try:
            _write(store, {"id": run_id, **record}, new=True)
            return run_id
        except AlreadyExists:
            store.remote.pull(["runs/"], locked=True)  # its record replaces ours in the cache


def load_run(store, run_id: str) -> dict[str, Any]:
    known = run_ids(store.root / "runs")
    with contextlib.suppress(RunNotFound):
        run_id = store.resolve_run(run_id)  # a run's tag names it too
    path = store.root / "runs" / f"{check_run_id(run_id, known)}.json"
    if not path.is_file() or path.is_symlink():
        raise RunNotFound(f"no run {run_id!r}; known runs: {', '.join(known) or 'none'}")
    from irpo_data.core.records import run_problem

    try:
        run = fsutil.parse_json(path.read_bytes())
    except (OSError, ValueError, UnicodeDecodeError):
        run = None
    why = "not JSON" if run is None else run_problem(run, run_id)
    if why is None:
        try:  # every key known, every value of its type
            CycleConfig.from_record(run["config"]).check()
        except (TypeError, ValueError, KeyError, AttributeError, InvalidData) as e:
            why = f"its config does not load ({str(e).splitlines()[0][:120] if str(e) else e})"
    if why is not None:
        raise InvalidData(f"runs/{run_id}.json is damaged ({why}); it cannot be read or resumed")
    return run


def _write(store, run: dict[str, Any], new: bool = False) -> None:
    """The run's record, in the store (on object storage: created there, or replaced only if no
    other writer changed it since this process read it)."""
    path = store.root / "runs" / f"{run['id']}.json"
    fsutil.write_atomic(path, json.dumps(run, indent=2, default=str).encode())
    if getattr(store, "remote", None) is not None:
        store.remote.put_record(f"runs/{run['id']}.json", path, create=new)


def resume(store, run_id: str, notify: Notify | None = None,
           progress: Reporter | None = None) -> dict[str, Any]:
    """Run (or continue) ``run_id`` to its end; finished steps are skipped.

    One process at a time: a second ``resume`` of the same run is refused in one line naming
    the process that holds it (two would each redo the unfinished step)."""
    from irpo_data.base.errors import StoreLocked

    load_run(store, run_id)  # an unknown run is named before any lock file is made
    path = store.root / "runs" / f"{run_id}.lock"
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(fsutil.file_lock(path, timeout=0))
        except StoreLocked:
            raise StoreLocked(f"run {run_id} is being run by another process"
                              f"{fsutil.lock_holders(path)}; wait for it or stop it first"
                              ) from None
        return _resume_locked(store, run_id, notify, progress)


def _resume_locked(store, run_id: str, notify: Notify | None,
                   progress: Reporter | None) -> dict[str, Any]:
    run = load_run(store, run_id)  # read again under the lock
    if run["status"] == "finished":
        raise InvalidData(f"run {run_id} is finished; start a new one with `irpo-data cycle`")
    config = CycleConfig.from_record(run["config"])
    notify = notify or (lambda message: None)
    runner = _Runner(store, run, config, notify, progress or Reporter())
    runner.run()
    run["status"] = "finished"
    _write(store, run)
    return run


def run_cycle(store, config: CycleConfig, notify: Notify | None = None,
              progress: Reporter | None = None) -> dict[str, Any]:
    return resume(store, new_run(store, config), notify, progress)


class _Runner:
    def __init__(self, store, run, config: CycleConfig, notify: Notify, progress: Reporter):
        self.store, self.run_file, self.config = store, run, config
        self.task = Task.of(config.task)  # resolved once, passed to every step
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

    def goal_count(self) -> int:
        return len(self.task.goal_keys(self.config.goals, self.config.seed))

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
        from irpo_train.rollout import ActorSpec, record

        name = self.name(0, "demos")
        found = self.existing_version(name)
        if found:
            return {"output": found, "name": name}
        c = self.config
        spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
        with self.progress.rollout("demos", self.goal_count(), self.task) as bar:
            version, stats = record(self.store, self.task, spec, c.goals, seed=c.seed,
                                    workers=c.workers, name=name, op="demos", progress=bar,
                                    executor=c.executor)
        if version is None:
            raise InvalidData("the demonstrator succeeded on no goal: D_0 would be empty")
        return {"output": version.id, "name": name, "tried": stats.tried,
                "succeeded": stats.succeeded}

    def bc(self, k: int, dataset: str) -> dict[str, Any]:
        from irpo_train.train import train_bc_on

        name = self.name(k, "bc")
        found = self.existing_policy(name)
        if found is None:
            found = train_bc_on(self.store, dataset, self.task, name=name,
                                epochs=self.config.bc_epochs, seed=self.config.seed + k,
                                device=self.config.device, reporter=self.progress).id
        return {"output": found, "name": name, "dataset": dataset}

    def ppo(self, k: int, init: str) -> dict[str, Any]:
        from irpo_train.train import train_ppo_from

        name = self.name(k, "ppo")
        found = self.existing_policy(name)
        c = self.config
        if found is None:
            callback = self.progress.ppo(f"PPO {k}")
            folder = self.store.root / "runs" / f"{self.run_file['id']}.ckpt" / f"ppo-{k}"
            found = train_ppo_from(self.store, init, self.task, name=name, preset=c.preset,
                                   train_goals=self.train_goals(), select_every=c.select_every,
                                   select_goals=c.select_keys(self.task),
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

    def train_goals(self) -> str | None:
        """PPO's training goals: the cycle's cells, unless ``ppo_goals`` is ``env`` or the task
        has one goal. A sample is named by its keys: PPO would draw ``sample:N`` again with its
        own seed (the cycle's seed + k), other cells than the cycle's."""
        c = self.config
        if c.ppo_goals != "cycle" or self.task.grid is None:
            return None
        return self.task.pinned_goals(c.goals, c.seed)

    def evaluate(self, policy: str, step: str) -> dict[str, Any]:
        from irpo_train.train import evaluate_policy

        c = self.config
        with self.progress.rollout("eval", self.goal_count(), self.task) as bar:
            result = evaluate_policy(self.store, policy, self.task, c.goals, seed=c.seed,
                                     workers=c.workers, progress=bar, run=self.run_file["id"],
                                     step=step)
        result.pop("goals")  # the run's config names them
        return {"policy": policy, "metrics": result}

    def keep_scores(self, k: int, selection) -> None:
        """Keep what PPO's selection ran, when it ran on the cycle's own goals in their order
        with the cycle's seed (deterministic actions, as the evaluations and rollouts)."""
        c = self.config
        cells = [int(x) for x in self.task.goal_keys(c.goals, c.seed)]
        if selection.seed == c.seed and [int(x) for x in selection.keys] == cells:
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

    def rollout_goals(self, k: int, dataset: str) -> str:
        """The goals of D'_k: the cycle's, a goal set of D_{k-1} (:mod:`irpo_data.ops.goalsets`),
        or goals of their own (``sample:N`` drawn anew each iteration, with seed + k)."""
        c = self.config
        if c.rollout_goals == "cycle":
            return c.goals
        if c.rollout_goals.startswith(("uncovered", "worst:")):
            return f"{c.rollout_goals}:{dataset}"  # uncovered[:N], worst:N
        return self.task.pinned_goals(c.rollout_goals, c.seed + k)  # grid, keys:…, sample:N

    def rollout(self, k: int, policy: str, dataset: str) -> dict[str, Any]:
        """D'_k and (on the cycle's goals) the evaluation of π_k*, from one deterministic pass
        over the goals."""
        from irpo_train.rollout import ActorSpec, record_evaluated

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
        total = len(self.task.goal_keys(goals, c.seed, self.store))
        # the kept checkpoint's episodes on the cycle's goals are this rollout's, when at hand
        ran = self.scored.get(k, (None, None))[1] if goals == c.goals and \
            c.rollout_steps is None else None
        with self.progress.rollout(f"rollout {k}", total, self.task) as bar:
            version, stats, metrics = record_evaluated(
                self.store, self.task, spec, goals, seed=c.seed, workers=c.workers, name=name,
                parents=[rec.id], keep=keep, progress=bar, executor=c.executor,
                like=self.store.get(dataset).spec, max_steps=c.rollout_steps,
                order_seed=c.seed + k, ran=ran)
        if goals == c.goals and c.rollout_steps is None:  # else eval_ppo evaluates apart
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
