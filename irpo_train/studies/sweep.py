"""A grid of whole runs, seeds × λ × arm, written into one store, then their comparison table.

The arms are the paper's comparison at equal PPO env steps (``bench/reproduce_reach.py``):

- ``irpo``: Algorithm 1 as the cycle runs it, K iterations of ``ppo_steps`` PPO steps with λ;
- ``fixed``: fixed-KL PPO from π_1^0 (BC on the demonstrator's D_0 with the cycle's first BC
  seed, so the cycle's own π_1^0) for K × ``ppo_steps`` steps (plus K − 1 warm-ups when the
  preset's warm-up is separate, as the cycle warms up K times), evaluated on the cycle's goals
  with the cycle's seed.

``executor="ray"``: every run is one Ray task (a local Ray, or the cluster ``RAY_ADDRESS``
names), which opens the store from its location string and writes through it; inside a task
the run's env groups step in local processes of its node. ``local``: the runs one after another
in this process.

Every run is named by the sweep and its grid point (``<sweep>-irpo-s0-l0.03`` tags the IRPO
run; the fixed arm's D_0, π_1^0 and policy are ``<sweep>-fixed-s0-l0.03-D0``, ``…-pi1_0`` and
``…``), so the same sweep given again finds the runs it finished and resumes the others (a cycle
from its run file, PPO from its last checkpoint). A run that fails is a row of the table with
its error; the others go on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import irpo_data
from irpo_data.base.errors import InvalidData, IrpoError, NotFound, RunNotFound
from irpo_data.core.refs import NAME
from irpo_train.base.checks import EXECUTORS
from irpo_train.envs.ray_cluster import WorkerLost, connect, get
from irpo_train.rollouts.rollout import ActorSpec, record
from irpo_train.task.cycle_config import CycleConfig
from irpo_train.task.ppo_config import warmup_timesteps
from irpo_train.task.task import Task

ARMS = ("irpo", "fixed")
Notify = Callable[[str], None]


@dataclass
class SweepConfig:
    """A sweep: the grid (``seeds`` × ``lambdas`` × ``arms``) and the settings every run of it
    shares (the cycle's, :class:`irpo_train.task.cycle_config.CycleConfig`)."""

    task: str = "reach"
    seeds: list[int] = field(default_factory=lambda: [0])
    lambdas: list[float] = field(default_factory=lambda: [0.1])
    """λ of each run: IRPO's at every iteration, and the fixed-KL arm's."""
    arms: list[str] = field(default_factory=lambda: list(ARMS))
    iterations: int = 2
    """K: IRPO's iterations; the fixed arm trains for K × ``ppo_steps``."""
    goals: str = "sample:64"
    """Goals of the demonstrator, the rollouts and every evaluation."""
    ppo_steps: int = 50_000
    value_warmup_steps: int | None = None
    """None: the preset's."""
    preset: str | None = None
    learning_rate: float | None = None
    envs: int | None = None
    env_processes: int | None = None
    select_every: int = 25_000
    select_goals: str = "sample:128"
    log_std_floor: float | None = None
    bc_epochs: int | None = None
    start: str | None = None
    """D_0 when it is not the demonstrator's (a version of the task)."""
    fixed_train_goals: str | None = None
    """Where the fixed arm's training episodes take their goals (None: the env's own)."""
    irpo_lambdas: list[float] | None = None
    """λ_k of each IRPO iteration instead of the point's λ at every one (the paper's attitude
    schedule, 1e-3 first); the fixed arm keeps the point's λ."""
    ppo_start: str = "restart"
    """IRPO's PPO start from iteration 2 on (:attr:`CycleConfig.ppo_start`): ``restart`` (the
    paper) or ``continue`` (V(s) from π_{k-1}*)."""
    workers: int = 1
    """Env processes of each run's rollouts, evaluations and checkpoint scores."""
    name: str | None = None
    """The sweep's name, the prefix of its runs' names (default: ``sweep-`` and a key of the
    settings, so the same settings find the same runs)."""

    def settings(self) -> dict[str, Any]:
        """What every run shares and what names them: all but the grid, the name and the
        worker count (which change no number)."""
        skip = ("seeds", "lambdas", "arms", "name", "workers")
        settings = {k: v for k, v in dataclasses.asdict(self).items() if k not in skip}
        if settings["ppo_start"] == "restart":  # the sweeps from before it name their runs so
            del settings["ppo_start"]
        return settings

    def prefix(self) -> str:
        if self.name is not None:
            return self.name
        text = json.dumps(self.settings(), sort_keys=True, default=str)
        return "sweep-" + hashlib.sha256(text.encode()).hexdigest()[:8]

    def points(self) -> list[RunPoint]:
        """Every run of the grid, seeds outermost, then λ, then arm."""
        return [RunPoint(self, arm, int(seed), float(lam))
                for seed in self.seeds for lam in self.lambdas for arm in self.arms]

    def check(self) -> None:
        """Refuse a grid or settings that cannot run, before any run starts."""
        bad_arms = [a for a in self.arms if a not in ARMS]
        if bad_arms or not self.arms or len(set(self.arms)) != len(self.arms):
            raise InvalidData(f"--arms takes {' and/or '.join(ARMS)}, each once, not "
                              f"{','.join(self.arms) or 'nothing'}")
        for what, values in (("--seeds", self.seeds), ("--lambdas", self.lambdas)):
            if not values or len(set(values)) != len(values):
                raise InvalidData(f"{what} needs one or more values, each once, not {values}")
        if any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= 2**31 - 1
               for s in self.seeds):
            raise InvalidData(f"--seeds must be whole numbers between 0 and {2**31 - 1}, not "
                              f"{self.seeds}")
        if not NAME.fullmatch(self.prefix() + "-fixed-s0-l0.1-pi1_0"):
            raise InvalidData(f"--name {self.name!r} cannot prefix run names: a letter, then "
                              "letters, digits, '_', '.' or '-', 50 characters at most")
        for point in self.points():
            point.cycle_config().check()


@dataclass
class RunPoint:
    """One run of a sweep: an arm at a seed and a λ."""

    sweep: SweepConfig
    arm: str
    seed: int
    lam: float

    @property
    def name(self) -> str:
        return f"{self.sweep.prefix()}-{self.arm}-s{self.seed}-l{self.lam:g}"

    def cycle_config(self):
        """The IRPO arm's cycle (the fixed arm takes its D_0, BC and PPO settings from it)."""
        s = self.sweep
        return CycleConfig(task=s.task, iterations=s.iterations, goals=s.goals, start=s.start,
                           preset=s.preset, total_timesteps=s.ppo_steps,
                           kl_coef=list(s.irpo_lambdas or [self.lam]),
                           learning_rate=s.learning_rate, value_warmup_steps=s.value_warmup_steps,
                           envs=s.envs, env_processes=s.env_processes, workers=s.workers,
                           select_every=s.select_every, select_goals=s.select_goals,
                           log_std_floor=s.log_std_floor, bc_epochs=s.bc_epochs,
                           ppo_start=s.ppo_start, seed=self.seed)

    def env_processes(self) -> int:
        """The processes its PPO steps in (the CPUs its Ray task asks for)."""
        config = self.cycle_config()
        return config.ppo_config(1, Task.of(config.task)).env_processes

    def as_dict(self) -> dict[str, Any]:
        return {"sweep": dataclasses.asdict(self.sweep), "arm": self.arm, "seed": self.seed,
                "lam": self.lam}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RunPoint:
        return cls(SweepConfig(**values["sweep"]), values["arm"], values["seed"], values["lam"])


# --------------------------------------------------------------------------- the two arms


def irpo_arm(store, point: RunPoint, notify: Notify | None = None) -> dict[str, Any]:
    """The IRPO run of ``point``: found by its tag (finished: reported again; else resumed) or
    started and tagged. Returns ``{"part": "irpo", "run", "bc", "records"}`` (the report's
    records, one per iteration)."""
    from irpo_train.loop.cycle import load_run, new_run, resume
    from irpo_train.report.report import report

    notify = notify or (lambda message: None)
    plan = None  # a new run's checked config, handed on; a resumed one is checked as read
    try:
        run = load_run(store, point.name)
        run_id = run["id"]
    except RunNotFound:
        config = point.cycle_config()
        plan = config.check()
        run, run_id = None, new_run(store, config, plan)
        store.run_refs.create(point.name, run_id)
    if run is None or run["status"] != "finished":
        notify(f"{point.name}: {'resuming' if run else 'running'} {run_id}")
        run = resume(store, run_id, notify=lambda m: notify(f"{point.name}: {m}"), plan=plan)
    bc = next(s for s in run["steps"] if s["kind"] == "bc" and s["iteration"] == 1)
    return {"part": "irpo", "run": run_id, "bc": bc["output"], "records": report(store, run_id)}


def fixed_steps(point: RunPoint) -> int:
    """The fixed-KL arm's PPO budget: IRPO's PPO steps in all, each iteration's warm-up
    included when the preset's warm-up is separate (so both arms step the envs as often)."""
    cycle = point.cycle_config()
    config = cycle.ppo_config(1, Task.of(cycle.task))
    steps = cycle.total_timesteps * cycle.iterations
    if config.warmup_mode == "separate":  # IRPO warms up K times, the fixed arm once
        rollout = config.n_steps * config.n_envs
        steps += (cycle.iterations - 1) * warmup_timesteps(config.value_warmup_steps, rollout)
    return steps


def fixed_arm(store, point: RunPoint, notify: Notify | None = None,
              bc: str | None = None) -> dict[str, Any]:
    """The fixed-KL run of ``point``: π_1^0 (``bc``, else BC on the demonstrator's D_0 as the
    cycle trains it, each found by name when already made), then one KL-PPO run of
    :func:`fixed_steps` steps with λ fixed (resumed from its checkpoint), evaluated like the
    cycle's policies. Returns ``{"part": "fixed", "bc", "policy", "metrics",
    "chosen_timesteps"}``."""
    from irpo_train.loop.train import (
        evaluate_policy,
        ppo_checkpoint_dir,
        train_bc_on,
        train_ppo_from,
    )

    notify = notify or (lambda message: None)
    config = point.cycle_config()
    task = Task.of(config.task)
    if bc is None:
        bc = _policy_named(store, f"{point.name}-pi1_0")
    if bc is None:
        d0 = config.start or _version_named(store, f"{point.name}-D0")
        if d0 is None:
            spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
            version, _ = record(store, task, spec, config.goals, seed=config.seed,
                                workers=config.workers, op="demos", name=f"{point.name}-D0")
            if version is None:
                raise InvalidData("the demonstrator succeeded on no goal: D_0 would be empty")
            d0 = version.id
        bc = train_bc_on(store, d0, task, seed=config.seed + 1, epochs=config.bc_epochs,
                         name=f"{point.name}-pi1_0").id
        notify(f"{point.name}: D_0 {d0[:12]}, π_1^0 {bc[:12]}")
    fixed = store.policies.get(point.name) if _policy_named(store, point.name) else None
    if fixed is None:  # not trained yet, or stopped at a checkpoint
        ppo = config.ppo_config(1, task)
        overrides = {"kl_coef": point.lam, "learning_rate": config.learning_rate,
                     "total_timesteps": fixed_steps(point),
                     "value_warmup_steps": ppo.value_warmup_steps, "n_envs": ppo.n_envs,
                     "env_processes": ppo.env_processes, "seed": config.seed + 1,
                     "log_std_floor": config.log_std_floor}
        select_goals, train_goals = config.select_keys(task), point.sweep.fixed_train_goals
        folder = ppo_checkpoint_dir(store, bc, task, task.ppo_config(config.preset, **overrides),
                                    config.select_every, select_goals, train_goals)
        fixed = train_ppo_from(store, bc, task, name=point.name, preset=config.preset,
                               train_goals=train_goals, select_goals=select_goals,
                               select_every=config.select_every, checkpoint_dir=folder,
                               resume=(folder / "state.json").is_file(),
                               notify=lambda m: notify(f"{point.name}: {m}"), **overrides)
    metrics = evaluate_policy(store, fixed.id, task, config.goals, seed=config.seed,
                              workers=config.workers)  # the cells and episodes the cycle's
    selection = fixed.card.get("selection") or {}
    return {"part": "fixed", "bc": bc, "policy": fixed.id, "metrics": metrics,
            "chosen_timesteps": selection.get("chosen_timesteps")}


def _policy_named(store, name: str) -> str | None:
    try:
        return store.policies.get(name).id
    except NotFound:
        return None


def _version_named(store, name: str) -> str | None:
    try:
        return store.get(name).id
    except NotFound:
        return None


# --------------------------------------------------------------------------- the grid


def run_point(location: str, point: dict[str, Any]) -> dict[str, Any]:
    """One run of a sweep where it runs (a Ray task, or this process): open the store at
    ``location`` and run the point's arm there. Returns the arm's result with the point and
    the PPO env steps it spent; a project error is returned as ``{"error": its line}``."""
    import torch

    torch.set_num_threads(1)
    run = RunPoint.from_dict(point)
    base = {"arm": run.arm, "seed": run.seed, "lambda": run.lam, "name": run.name}
    try:
        store = irpo_data.open_store(location)
        arm = irpo_arm if run.arm == "irpo" else fixed_arm
        result = arm(store, run)
        return base | result | {"ppo_env_steps": _ppo_env_steps(store, result)}
    except IrpoError as e:
        return base | {"error": f"{type(e).__name__}: {e}"}


def _ppo_env_steps(store, result: dict[str, Any]) -> int:
    """The PPO env steps a run spent, warm-ups included: its policies' cards say."""
    policies = ([r["ppo_policy"] for r in result["records"] if r.get("ppo_policy")]
                if result["part"] == "irpo" else [result["policy"]])
    return sum(int(store.policies.get(p).card["metrics"]["timesteps"]) for p in policies)


def store_location(store) -> str:
    """The string a worker opens the store from: the store's own location where it has one
    (another backend's URL), else its folder's absolute path."""
    location = getattr(store, "location", None)
    return str(location) if location else str(store.root.resolve())


@dataclass
class SweepResult:
    runs: list[dict[str, Any]]
    """Each run's result (:func:`run_point`), in the grid's order."""
    name: str

    def rows(self) -> list[dict[str, Any]]:
        """The comparison table: a row per run, then per λ and arm the mean over seeds."""
        rows = [_row(r) for r in self.runs]
        for lam in dict.fromkeys(r["lambda"] for r in self.runs):
            for arm in dict.fromkeys(r["arm"] for r in self.runs):
                done = [r for r in rows if r["lambda"] == lam and r["arm"] == arm
                        and r["return"] is not None]
                if len(done) > 1:
                    rows.append(_mean_row(arm, lam, done))
        return rows

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.runs if "error" in r]

    def raise_if_failed(self) -> None:
        """:class:`SweepFailed`, in one line, when a run failed."""
        if self.failed:
            first = self.failed[0]
            raise SweepFailed(f"{len(self.failed)} of {len(self.runs)} runs failed (the first, "
                              f"{first['name']}: {first['error']}); the same sweep resumes them")


class SweepFailed(IrpoError):
    """One or more runs of a sweep failed (the others finished; the table shows them)."""


def _row(run: dict[str, Any]) -> dict[str, Any]:
    row = {"arm": run["arm"], "seed": str(run["seed"]), "lambda": run["lambda"],
           "run": run["name"], "ppo_env_steps": run.get("ppo_env_steps"), "success": None,
           "return": None, "length": None, "error": run.get("error")}
    if "records" in run:
        last = run["records"][-1]
        row |= {"success": last.get("ppo_success"), "return": last.get("ppo_return"),
                "length": last.get("ppo_length")}
    elif "metrics" in run:
        m = run["metrics"]
        row |= {"success": m.get("success_rate"), "return": m.get("return_mean"),
                "length": m.get("length_mean")}
    return row


def _mean_row(arm: str, lam: float, rows: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        values = [r[key] for r in rows if r[key] is not None]
        return float(np.mean(values)) if values else None

    return {"arm": arm, "seed": f"mean of {len(rows)}", "lambda": lam, "run": "",
            "ppo_env_steps": rows[0]["ppo_env_steps"], "success": mean("success"),
            "return": mean("return"), "length": mean("length"), "error": None}


def sweep(store, config: SweepConfig, *, executor: str = "ray",
          notify: Notify | None = None) -> SweepResult:
    """Run every point of ``config``'s grid (finished ones are found, the others run or
    resume), as Ray tasks or here one after another, into ``store``."""
    config.check()
    if executor not in EXECUTORS:
        raise InvalidData(f"unknown executor {executor!r}; use {' or '.join(EXECUTORS)}")
    store.check_writable()
    notify = notify or (lambda message: None)
    points, location = config.points(), store_location(store)
    notify(f"sweep {config.prefix()}: {len(points)} runs into {location}")
    if executor == "local":
        runs = []
        for i, point in enumerate(points, 1):
            runs.append(run_point(location, point.as_dict()))
            notify(f"{_done_line(runs[-1])} ({i} of {len(points)})")
    else:
        runs = _on_ray(points, location, notify)
    return SweepResult(runs, config.prefix())


def _on_ray(points: list[RunPoint], location: str, notify: Notify) -> list[dict[str, Any]]:
    """Each point as a Ray task of its PPO's CPUs, results in the grid's order; a task lost
    with its worker is a row saying so (never silently run again: the sweep given again
    resumes it)."""

    cpus = [p.env_processes() for p in points]
    ray = connect(min(sum(cpus), os.cpu_count() or 1))
    biggest = max((n.get("Resources", {}).get("CPU", 0) for n in ray.nodes() if n.get("Alive")),
                  default=0)
    if max(cpus) > biggest:
        raise InvalidData(f"a run steps its envs in {max(cpus)} processes, and no node of this "
                          f"Ray has that many CPUs (at most {biggest:g}): lower --env-processes")
    task = ray.remote(max_retries=0)(run_point)
    refs = {task.options(num_cpus=n).remote(location, p.as_dict()): i
            for i, (p, n) in enumerate(zip(points, cpus, strict=True))}
    runs: list[dict[str, Any] | None] = [None] * len(points)
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        i = refs[ready[0]]
        point = points[i]
        try:
            runs[i] = get(ray, ready[0], f"the Ray task of run {point.name}")
        except WorkerLost as e:
            runs[i] = {"arm": point.arm, "seed": point.seed, "lambda": point.lam,
                       "name": point.name, "error": f"{e}; the same sweep resumes it"}
        notify(f"{_done_line(runs[i])} ({len(points) - len(pending)} of {len(points)})")
    return [r for r in runs if r is not None]


def _done_line(run: dict[str, Any]) -> str:
    return f"{run['name']}: " + (f"failed ({run['error']})" if "error" in run else "done")
