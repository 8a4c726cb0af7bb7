"""Record a policy's or a demonstrator's trajectories straight into a new version.

One episode per goal, seeded per goal (``seed + goal_key``), so the same goal always gives the
same trajectory. Episodes are collected in memory (in goal order, whatever the worker count) and
committed as one segment and one version at the end: an interrupted rollout writes nothing.
A demonstrator that diverges (a non-finite observation) has its episode dropped and counted.
"""

from __future__ import annotations

import copy
import ctypes
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from irpo_data import Episode
from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.task.card import TaskCard
from irpo_train.base.checks import EXECUTORS
from irpo_train.envs.ray_cluster import connect, get
from irpo_train.rollouts.metrics import summarise
from irpo_train.task.task import GoalSet, Task

Progress = Callable[["RolloutStats"], None]


@dataclass(frozen=True)
class ActorSpec:
    """What acts, in a form a worker process can rebuild: a demonstrator by name, or a stored
    policy by its artifact folder."""

    kind: str  # "demonstrator" | "policy"
    ref: str  # demonstrator name, or the policy's artifact folder
    label: str  # what episodes record as their source
    deterministic: bool = True


@dataclass
class RolloutStats:
    tried: int = 0
    succeeded: int = 0
    diverged: int = 0
    steps: int = 0
    seconds: float = 0.0

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds else 0.0

    @classmethod
    def of(cls, runs: list[tuple[int, Episode | None]]) -> RolloutStats:
        """The counts of ``(key, episode or None)`` runs: each tried, None diverged."""
        kept = [ep for _, ep in runs if ep is not None]
        return cls(tried=len(runs), succeeded=sum(bool(ep.success) for ep in kept),
                   diverged=len(runs) - len(kept), steps=sum(ep.length for ep in kept))

    def add(self, other: RolloutStats) -> None:
        self.tried += other.tried
        self.succeeded += other.succeeded
        self.diverged += other.diverged
        self.steps += other.steps


@dataclass
class RolloutResult:
    episodes: list[Episode]
    goal_keys: list[int]
    stats: RolloutStats = field(default_factory=RolloutStats)


class PolicyActor:
    """obs -> action of an SB3 policy, fed the project's flat observation layout
    (:mod:`irpo_train.policy.spaces`); ``reset()`` draws new gSDE noise for stochastic actions."""

    def __init__(self, policy, deterministic: bool = True):
        self.policy = policy
        self.deterministic = deterministic
        from irpo_train.policy.forward import mean_action, plain_mean

        # decided once, not per step: π's mean without predict()'s overhead, where it is that
        self._mean = mean_action if deterministic and plain_mean(policy) else None

    def reset(self) -> None:
        if not self.deterministic and getattr(self.policy, "use_sde", False):
            self.policy.reset_noise()

    def __call__(self, obs: Any) -> np.ndarray:
        from irpo_train.policy.spaces import flatten_obs

        flat = flatten_obs(obs) if isinstance(obs, dict) else obs
        if self._mean is not None:
            return self._mean(self.policy, flat)
        action, _ = self.policy.predict(flat, deterministic=self.deterministic)
        return action


def make_actor(task: Task, spec: ActorSpec, env) -> Callable[[Any], np.ndarray]:
    """obs -> action for a demonstrator or a stored policy."""
    if spec.kind == "demonstrator":
        return task.demonstrator(spec.ref)
    import torch

    from irpo_train.policy.policy_io import load_policy

    torch.set_num_threads(1)  # one per process: the worker processes already share the cores
    policy = load_policy(spec.ref)
    check_fits(policy, env, task.name)
    return PolicyActor(policy, spec.deterministic)


def check_fits(policy, env, task: str) -> None:
    """Refuse a policy whose observation or action shape is not the task's."""
    import gymnasium as gym

    obs_dim = gym.spaces.flatdim(env.observation_space)
    got_obs = int(np.prod(policy.observation_space.shape))
    got_act = tuple(policy.action_space.shape)
    if got_obs != obs_dim or got_act != tuple(env.action_space.shape):
        raise SchemaMismatch(
            f"policy spaces (obs {got_obs}, action {got_act}) do not fit task {task!r} "
            f"(obs {obs_dim}, action {tuple(env.action_space.shape)})"
        )


def run_episode(env, actor, goal: np.ndarray | None, seed: int,
                max_steps: int | None = None) -> Episode | None:
    """One episode from ``reset(seed, options={"goal": goal})`` to termination, truncation or
    ``max_steps``; None when the state stops being finite (the episode is dropped and counted).
    ``success`` is the last step's ``info["is_success"]``, None where the env reports none."""
    if hasattr(actor, "reset"):
        actor.reset()
    obs, info = env.reset(seed=seed, options=None if goal is None else {"goal": goal})
    observations, actions, rewards, terms, truncs = [obs], [], [], [], []
    while True:
        action = np.asarray(actor(obs), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        terms.append(terminated)
        truncs.append(truncated)
        observations.append(obs)
        if not _finite(obs) or not math.isfinite(float(reward)):
            return None
        if terminated or truncated or (max_steps is not None and len(actions) >= max_steps):
            break
    if isinstance(obs, dict):
        stacked: Any = {k: np.stack([o[k] for o in observations]) for k in obs}
    else:
        stacked = np.stack(observations)
    success = info.get("is_success")
    return Episode(
        obs=stacked, action=np.stack(actions), reward=np.asarray(rewards, np.float64),
        terminated=np.asarray(terms, bool), truncated=np.asarray(truncs, bool),
        success=None if success is None else bool(success),
    )


def _finite(obs: Any) -> bool:
    if isinstance(obs, dict):
        return all(np.isfinite(v).all() for v in obs.values())
    return bool(np.isfinite(obs).all())


def _goals_of(card: TaskCard, keys: np.ndarray) -> list[np.ndarray | None]:
    """The goal each key's episode is reset to: its grid cell's centre (float32, as the envs
    take it), or None for single-goal tasks."""
    if card.grid is None:
        return [None] * len(keys)
    return list(card.grid.centers(keys).astype(np.float32))


MAX_WORKERS = 4 * (os.cpu_count() or 1)
"""The most rollout worker processes a command may start."""


def check_workers(workers: int) -> None:
    """Refuse a worker count outside 1 … :data:`MAX_WORKERS`, before any process starts."""
    if not 1 <= workers <= MAX_WORKERS:
        raise InvalidData(f"--workers must be between 1 and {MAX_WORKERS} (4 per CPU core), "
                          f"got {workers}")


def run_goals(env, actor, card: TaskCard, keys, seed: int
              ) -> Iterator[tuple[int, Episode | None]]:
    """Each key's episode (None if it diverged), reset to its cell's centre with seed
    ``seed + key``: the one convention of recordings, evaluations and checkpoint scores."""
    keys = [int(k) for k in keys]
    for key, goal in zip(keys, _goals_of(card, np.asarray(keys)), strict=True):
        yield key, run_episode(env, actor, goal, seed + key)


_ACTORS: dict[tuple[str, ActorSpec], tuple[Any, Callable[[Any], np.ndarray]]] = {}
"""Per process: the environment and actor of each (task, actor), kept across chunks so that a
worker builds them once (PyBullet's start-up alone costs as much as dozens of steps)."""


def _env_and_actor(task: Task, spec: ActorSpec):
    if (task.name, spec) not in _ACTORS:
        env = task.make_env()
        try:
            _ACTORS[(task.name, spec)] = (env, make_actor(task, spec, env))
        except BaseException:
            env.close()
            raise
    return _ACTORS[(task.name, spec)]


def _close_actors() -> None:
    while _ACTORS:
        env, _ = _ACTORS.popitem()[1]
        env.close()


def _chunk_worker(args) -> tuple[list[tuple[int, Episode]], RolloutStats]:
    """Run one chunk of goals with this process's environment and actor."""
    task, spec, keys, seed, keep = args
    env, actor = _env_and_actor(task, spec)
    runs = list(run_goals(env, actor, task.card, keys, seed))
    # the budget's prefix counts a diverged goal as tried: it is kept as (key, None)
    out = [(key, ep) for key, ep in runs if keep == "budget" or (
        ep is not None and (keep == "all" or ep.success))]
    return out, RolloutStats.of(runs)


def die_with_parent(parent: int) -> None:
    """In a worker process of ``parent`` (its pid, read before the pool started): be killed
    when that process dies, however it dies
    (Linux; elsewhere a no-op). A pool's workers otherwise outlive a parent killed by a
    signal, each holding its own copy of the parent's end of the task queue."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the line above ran
        os._exit(1)


def _execute(jobs: list, workers: int, executor: str, worker: Callable | None = None):
    """Yield ``worker(job)`` (default :func:`_chunk_worker`) of each job, in order. A consumer
    may stop early (an env-step budget): the jobs not yet started are then cancelled."""
    worker = worker or _chunk_worker
    if executor == "ray":
        ray = connect(workers)  # a local Ray of `workers` CPUs, or the cluster of RAY_ADDRESS
        remote = ray.remote(worker)  # Ray reruns a task lost with its node: it writes nothing
        refs = [remote.remote(job) for job in jobs]
        got = 0
        try:
            for ref in refs:
                yield get(ray, ref, "a rollout task")
                got += 1
        finally:  # cancel only what has not finished: Ray aborts on cancelling a done task
            rest = refs[got:]
            if rest:
                _, pending = ray.wait(rest, num_returns=len(rest), timeout=0)
                for ref in pending:
                    ray.cancel(ref)
    elif workers == 1:
        try:
            for job in jobs:
                yield worker(job)
        finally:
            _close_actors()
    else:
        with ProcessPoolExecutor(workers, initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            queue = [pool.submit(worker, job) for job in jobs[: 2 * workers]]
            rest = iter(jobs[2 * workers :])
            try:
                while queue:
                    result = queue.pop(0).result()
                    job = next(rest, None)
                    if job is not None:
                        queue.append(pool.submit(worker, job))
                    yield result
            finally:
                for future in queue:
                    future.cancel()


def budget_prefix(lengths: list[int], max_steps: int) -> int:
    """How many episodes, in order, a budget of ``max_steps`` env steps pays for: episodes run
    while fewer than ``max_steps`` steps are spent (the last may cross the budget)."""
    spent = 0
    for i, n in enumerate(lengths):
        if spent >= max_steps:
            return i
        spent += n
    return len(lengths)


def rollout(
    task: Task | str,
    spec: ActorSpec,
    goal_keys: np.ndarray,
    *,
    seed: int = 0,
    keep: str = "successful",
    workers: int = 1,
    progress: Progress | None = None,
    chunk: int = 16,
    executor: str = "local",
    max_steps: int | None = None,
) -> RolloutResult:
    """Run ``spec`` on every goal; keep the successful episodes (``keep="all"``: every one).

    ``max_steps``: an env-step budget. The goals tried are the first ones in the order given,
    while fewer than ``max_steps`` steps are spent (the last episode may cross it; a diverged
    one counts as tried, with no steps). No chunk starts once the budget is spent; the rest of
    the chunk that spent it, and chunks already running in other workers, are discarded.

    Goals split into chunks; ``executor="local"`` runs them in this process (one worker) or a
    process pool, ``"ray"`` as Ray tasks (a local Ray, or the cluster ``RAY_ADDRESS`` names).
    Results come back in goal order either way, and only this process writes to the store."""
    if executor not in EXECUTORS:
        raise InvalidData(f"unknown executor {executor!r}; use {' or '.join(EXECUTORS)}")
    if keep not in ("successful", "all"):
        raise InvalidData(f"--keep must be successful or all, not {keep!r}")
    task = Task.of(task)
    check_workers(workers)
    workers = min(workers, max(1, len(goal_keys)))  # never more processes than goals
    if max_steps is not None and max_steps < 1:
        raise InvalidData(f"a rollout step budget must be at least 1, not {max_steps}")
    keys = [int(k) for k in goal_keys]
    chunks = [keys[i:i + chunk] for i in range(0, len(keys), chunk)]
    jobs = [(task, spec, c, seed, keep if max_steps is None else "budget") for c in chunks]
    total = RolloutStats()
    kept: list[tuple[int, Episode]] = []
    start = time.perf_counter()

    def absorb(result) -> None:
        episodes, stats = result
        kept.extend(episodes)
        total.add(stats)
        total.seconds = time.perf_counter() - start
        if progress is not None:
            progress(total)

    for result in _execute(jobs, workers, executor):
        absorb(result)
        if max_steps is not None and total.steps >= max_steps:
            break
    order = {k: i for i, k in enumerate(keys)}
    kept.sort(key=lambda pair: order[pair[0]])
    if max_steps is not None:
        tried = kept[: budget_prefix([0 if e is None else e.length for _, e in kept], max_steps)]
        kept = [(k, e) for k, e in tried if e is not None]
        total.tried, total.diverged = len(tried), len(tried) - len(kept)
        total.steps = sum(e.length for _, e in kept)
        total.succeeded = sum(bool(e.success) for _, e in kept)
        if keep == "successful":
            kept = [(k, e) for k, e in kept if e.success]
    return RolloutResult([e for _, e in kept], [k for k, _ in kept], total)


MAX_PLAY_EPISODES = 100_000
MAX_PLAY_SECONDS = 86_400


def _play_worker(args) -> tuple[int, Episode | None]:
    task, index, seed, steps = args
    cls = task.play_class()
    actor, env = cls(seed=seed + index), cls.make_env()
    try:
        goal = np.asarray(cls.start_goal, np.float32)
        return index, run_episode(env, actor, goal, seed + index, max_steps=steps)
    finally:
        env.close()


def play(task: Task | str, episodes: int, seconds: float, *, seed: int = 0, workers: int = 1,
         progress: Progress | None = None) -> RolloutResult:
    """``episodes`` free flights of the task's play actor, ``seconds`` each (fewer where the
    flight ends: a crash or an extreme state), seeded ``seed + i``; in episode order."""
    if episodes < 1 or not seconds > 0 or not math.isfinite(seconds):
        raise InvalidData(f"play needs --episodes >= 1 and --seconds > 0, not {episodes} and "
                          f"{seconds}")
    if episodes > MAX_PLAY_EPISODES or seconds > MAX_PLAY_SECONDS:
        raise InvalidData(f"play takes at most {MAX_PLAY_EPISODES:,} flights of at most "
                          f"{MAX_PLAY_SECONDS:,} s (a day) each, not {episodes:,} of {seconds:,} s")
    task = Task.of(task)
    check_workers(workers)
    workers = min(workers, episodes)  # never more processes than flights
    cls = task.play_class()
    steps = max(1, round(seconds / cls.step_seconds))
    jobs = [(task, i, seed, steps) for i in range(episodes)]
    total, kept = RolloutStats(), []
    start = time.perf_counter()
    for index, ep in _execute(jobs, workers, "local", _play_worker):
        total.tried += 1
        if ep is None:
            total.diverged += 1
        else:
            total.steps += ep.length
            kept.append((index, ep))
        total.seconds = time.perf_counter() - start
        if progress is not None:
            progress(total)
    return RolloutResult([e for _, e in kept], [i for i, _ in kept], total)


def record_play(store, task: Task | str, episodes: int, seconds: float, *, seed: int = 0,
                workers: int = 1, name: str | None = None, progress: Progress | None = None):
    """Record free flights of the task's play actor as a new version (``source`` =
    ``play:<actor>``), for ``irpo-data relabel``. Returns ``(version or None, stats)``."""
    store.check_new_name(name)
    task = Task.of(task)
    result = play(task, episodes, seconds, seed=seed, workers=workers, progress=progress)
    if not result.episodes:
        return None, result.stats
    label = f"play:{task.play_class().__name__}"
    params = {"actor": "play", "actor_ref": label, "episodes": episodes, "seconds": seconds,
              "seed": seed, "tried": result.stats.tried, "diverged": result.stats.diverged}
    version = store.ingest(result.episodes, task=task.name, op="play", params=params,
                           source=label, name=name)
    return version, result.stats


def _already_ran(ran: RolloutResult, keys, spec: ActorSpec, max_steps: int | None
                 ) -> RolloutResult:
    """A copy of ``ran`` once it is checked to be every goal of ``keys``, in their order, run
    by a deterministic actor without a step budget."""
    order, got = [int(k) for k in keys], set(ran.goal_keys)
    if (max_steps is not None or not spec.deterministic or ran.stats.tried != len(order)
            or [k for k in order if k in got] != list(ran.goal_keys)):
        raise InvalidData("episodes already run stand for a rollout only of every goal, in "
                          "order, by a deterministic actor without a step budget")
    return RolloutResult(list(ran.episodes), list(ran.goal_keys), copy.copy(ran.stats))


def _cast_like(ep: Episode, spec: dict[str, Any]) -> Episode:
    """``ep`` with its observations, actions and rewards in the dtypes of step schema ``spec``."""
    def cast(a: np.ndarray, field: dict[str, Any]) -> np.ndarray:
        return a.astype(field["dtype"], copy=False)

    obs_spec = spec["obs"]
    obs = ({k: cast(v, obs_spec["fields"][k]) for k, v in ep.obs.items()}
           if isinstance(ep.obs, dict) and "fields" in obs_spec else cast(ep.obs, obs_spec))
    return Episode(obs=obs, action=cast(ep.action, spec["action"]),
                   reward=cast(ep.reward, spec["reward"]), terminated=ep.terminated,
                   truncated=ep.truncated, success=ep.success, goal=ep.goal, extra=ep.extra)


def record(store, task: Task | str, spec: ActorSpec, goals: str | GoalSet | None = None,
           **options: Any):
    """Roll out and commit the kept episodes as a new version (``source`` = the actor).

    ``options`` are :func:`record_evaluated`'s (``seed``, ``keep``, ``workers``, ``name``,
    ``parents``, ``op``, ``progress``, ``executor``, ``like``).

    Returns ``(version or None, stats)``: None when no episode was kept (nothing is written)."""
    version, stats, _ = record_evaluated(store, task, spec, goals, evaluate=False, **options)
    return version, stats


def record_evaluated(
    store,
    task: Task | str,
    spec: ActorSpec,
    goals: str | GoalSet | None = None,
    *,
    seed: int = 0,
    keep: str = "successful",
    workers: int = 1,
    name: str | None = None,
    parents: list[str] | None = None,
    op: str = "rollout",
    progress: Progress | None = None,
    executor: str = "local",
    like: dict[str, Any] | None = None,
    evaluate: bool = True,
    max_steps: int | None = None,
    order_seed: int | None = None,
    ran: RolloutResult | None = None,
):
    """Roll out ``spec`` on the goals, commit the kept episodes as a new version, and (with
    ``evaluate``) summarise every episode (``irpo_train.rollouts.metrics.summarise``: success rate,
    return and length): the cycle's D'_k and its evaluation of π_k* are one pass.

    ``goals``: a spec, or a :class:`~irpo_train.task.task.GoalSet` the caller resolved (its
    spec is what the manifest records); None: the task's default goals.

    ``like``: a version's step schema (``Version.spec``) whose dtypes the episodes take, so that
    the result can be boosted into that version (a D4RL import keeps float32 observations where
    a MuJoCo environment gives float64).

    ``max_steps``: an env-step budget; the goals are then tried in an order shuffled with
    ``order_seed`` (default ``seed``) until it is spent (:func:`rollout`), and the metrics cover
    the goals tried.

    ``ran``: these goals' episodes, already run by the same deterministic actor with the same
    seed (:meth:`irpo_train.algos.selection.BestCheckpoint.best_rollout`, as :func:`rollout` with
    ``keep="all"`` gives them): committed as they are instead of being run again.

    Returns ``(version or None, stats, metrics or None)``."""
    store.check_new_name(name)  # a taken name is refused before the rollout, not after it
    task = Task.of(task)
    goals = task.goal_set(goals or task.default_goals, seed, store)
    keys = goals.keys
    if max_steps is not None:
        keys = np.random.default_rng(seed if order_seed is None else order_seed).permutation(keys)
    if ran is None:
        result = rollout(task, spec, keys, seed=seed, keep="all" if evaluate else keep,
                         workers=workers, progress=progress, executor=executor,
                         max_steps=max_steps)
    else:
        result = _already_ran(ran, keys, spec, max_steps)
        if progress is not None:
            progress(result.stats)
    metrics = summarise(result.episodes, result.stats.tried) if evaluate else None
    if keep == "successful":
        pairs = [(k, e) for k, e in zip(result.goal_keys, result.episodes, strict=True)
                 if e.success]
        result.goal_keys, result.episodes = [k for k, _ in pairs], [e for _, e in pairs]
    if not result.episodes:
        return None, result.stats, metrics
    if like is not None:
        result.episodes = [_cast_like(ep, like) for ep in result.episodes]
    params = {"actor": spec.kind, "actor_ref": spec.label, "goals": goals.spec, "seed": seed,
              "keep": keep, "tried": result.stats.tried, "succeeded": result.stats.succeeded,
              "diverged": result.stats.diverged, "env_steps": result.stats.steps}
    if max_steps is not None:  # the order the goals were tried in, so that it can be rerun
        params["max_steps"] = max_steps
        params["order_seed"] = seed if order_seed is None else order_seed
    version = store.ingest(result.episodes, task=task.name, op=op, params=params,
                           parents=parents or [], source=spec.label, name=name)
    return version, result.stats, metrics
