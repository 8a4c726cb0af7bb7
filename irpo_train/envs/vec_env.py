"""Training environments for PPO: N copies of a task's env, stepped in P processes.

- P = 1: SB3's ``DummyVecEnv``, every env in this process.
- P > 1: :class:`ProcessGroupVecEnv`: the N envs split into P contiguous groups, each group a
  ``DummyVecEnv`` in its own worker process. P = N is SB3's ``SubprocVecEnv`` layout; P < N lets
  8 envs (the authors' rollout of 8 × 256) share the 2 cores of a small machine.

Env i is seeded ``seed + i`` by SB3 (``VecEnv.seed``), whichever process holds it, so a run gives
the same numbers for any P. Each env is the task's env with flat observations (the project's one
layout) inside a ``Monitor`` (episode returns for logging). ``normalize_reward`` wraps the whole in
``VecNormalize(norm_obs=False, norm_reward=True, gamma=γ)``, the authors' reward scaling; its
running statistics are plain numbers (:func:`normalizer_state`), saved without pickle.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize, unwrap_vec_normalize
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

from irpo_data.base.errors import InvalidData
from irpo_train.envs.env_groups import GroupedEnvs, concat_obs, env_groups, group_noise
from irpo_train.envs.ray_envs import RayGroupVecEnv
from irpo_train.policy.grouped_rollout import collect_group
from irpo_train.policy.spaces import check_sorted
from irpo_train.task.ppo_config import MAX_ENVS
from irpo_train.task.task import Task


class GoalSet(gym.Wrapper):
    """Each episode's goal drawn uniformly from a fixed set (grid cell centres) instead of the
    env's own distribution, with a generator seeded by the ``seed`` given to ``reset``.

    The cycle trains PPO on the goals it evaluates and rolls out on: a BC policy cloned from
    demos of 200 cells fails nearly every goal drawn from the whole range, and PPO then sees
    no success to learn from."""

    def __init__(self, env: gym.Env, goals: np.ndarray) -> None:
        super().__init__(env)
        self.goals = np.asarray(goals, dtype=np.float32)
        if self.goals.ndim != 2 or not len(self.goals):
            raise InvalidData("a goal set needs at least one goal")
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if not (options and options.get("goal") is not None):
            goal = self.goals[self._rng.integers(len(self.goals))]
            options = {**(options or {}), "goal": goal}
        return self.env.reset(seed=seed, options=options)


class FailurePenalty(gym.Wrapper):
    """An episode that terminates without success (a crash, an extreme state) is charged the
    step reward ``r`` for every step left to the episode limit, discounted::

        r_T ← r_T + r · (1 − γ^n) / (1 − γ),   n = limit − T   (the steps left)

    so that ending early is never better than flying on (the authors' attitude env, r = −1, its
    worst step reward). Success (``info["is_success"]``), truncation and every other step are
    left as they are."""

    def __init__(self, env: gym.Env, reward: float, gamma: float, limit: int) -> None:
        super().__init__(env)
        if not (np.isfinite(reward) and reward < 0) or not 0 < gamma <= 1 or limit < 1:
            raise InvalidData(f"a failure penalty needs a finite negative reward, γ in (0, 1] "
                              f"and an episode limit >= 1, got {reward}, {gamma}, {limit}")
        self.penalty_reward, self.gamma, self.limit = float(reward), float(gamma), int(limit)
        self._steps = 0

    def steps_left_value(self, n: int) -> float:
        """``r · (1 − γ^n) / (1 − γ)`` (``r · n`` when γ = 1)."""
        if n <= 0:
            return 0.0
        if self.gamma == 1:
            return self.penalty_reward * n
        return self.penalty_reward * (1 - self.gamma ** n) / (1 - self.gamma)

    def reset(self, **kwargs: Any):
        self._steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        if terminated and not info.get("is_success", False):
            reward = float(reward) + self.steps_left_value(self.limit - self._steps)
        return obs, reward, terminated, truncated, info


def task_env(task: Task | str, goals: np.ndarray | None = None,
             max_episode_steps: int | None = None,
             failure_penalty: tuple[float, float] | None = None) -> gym.Env:
    """The task's env with flat observations, in a ``Monitor``; with ``goals``, episodes
    draw their goal from them (:class:`GoalSet`); ``max_episode_steps`` replaces the task's
    episode limit (None: keep it); ``failure_penalty = (r, γ)`` charges an episode that ends
    without success for its steps left (:class:`FailurePenalty`; None: no charge)."""
    task = Task.of(task)
    env = task.make_env() if max_episode_steps is None else \
        task.make_env(max_episode_steps=int(max_episode_steps))
    if goals is not None:
        env = GoalSet(env, goals)
    if failure_penalty is not None:
        limit = (max_episode_steps or task.card.max_episode_steps
                 or getattr(env.spec, "max_episode_steps", None))
        if limit is None:
            raise InvalidData(f"a failure penalty needs an episode limit; task {task.name!r} "
                              "has none")
        env = FailurePenalty(env, failure_penalty[0], failure_penalty[1], int(limit))
    if isinstance(env.observation_space, gym.spaces.Dict):
        check_sorted(env.observation_space)
        env = gym.wrappers.FlattenObservation(env)
    return Monitor(env)


def make_training_env(task: Task | str, n_envs: int = 1, processes: int = 1, *,
                      normalize_reward: bool = False, gamma: float = 0.99,
                      goals: np.ndarray | None = None,
                      max_episode_steps: int | None = None,
                      failure_penalty: float | None = None, executor: str = "local") -> VecEnv:
    """``n_envs`` envs of ``task`` over ``processes`` processes (``executor="ray"``: as many Ray
    actors, :class:`irpo_train.envs.ray_envs.RayGroupVecEnv`), rewards optionally normalised,
    goals optionally drawn from ``goals`` (:class:`GoalSet`), episodes truncated at
    ``max_episode_steps`` (None: the task's own limit), an episode that ends without success
    charged ``failure_penalty`` per step left, discounted by ``gamma`` (:class:`FailurePenalty`;
    None: not charged)."""
    if not 1 <= n_envs <= MAX_ENVS:
        raise InvalidData(f"the number of envs must be between 1 and {MAX_ENVS}, got {n_envs}")
    if not 1 <= processes <= n_envs:
        raise InvalidData(f"env processes must be between 1 and the number of envs ({n_envs}), "
                          f"got {processes}")
    penalty = None if failure_penalty is None else (float(failure_penalty), float(gamma))
    fns = [functools.partial(task_env, task, goals, max_episode_steps, penalty)
           for _ in range(n_envs)]
    if executor == "ray":
        venv: VecEnv = RayGroupVecEnv(fns, processes)
    elif executor == "local":
        venv = DummyVecEnv(fns) if processes == 1 else ProcessGroupVecEnv(fns, processes)
    else:
        raise InvalidData(f"unknown executor {executor!r}; use local or ray")
    if normalize_reward:
        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=gamma)
    return venv


def normalizer_state(env: VecEnv) -> dict[str, Any] | None:
    """The reward normaliser's running statistics as JSON values (None: rewards not normalised).

    ``returns`` is each env's running discounted return, needed to continue a run exactly."""
    norm = unwrap_vec_normalize(env)
    if norm is None:
        return None
    rms = norm.ret_rms
    return {"ret_mean": float(np.asarray(rms.mean)), "ret_var": float(np.asarray(rms.var)),
            "count": float(rms.count), "gamma": float(norm.gamma), "epsilon": float(norm.epsilon),
            "clip_reward": float(norm.clip_reward),
            "returns": [float(x) for x in np.asarray(norm.returns).ravel()]}


def restore_normalizer(env: VecEnv, state: dict[str, Any] | None) -> None:
    """Put :func:`normalizer_state`'s values back; refuses a state that does not fit ``env``."""
    norm = unwrap_vec_normalize(env)
    if (norm is None) != (state is None):
        raise InvalidData("the checkpoint and the run disagree on reward normalisation")
    if norm is None or state is None:
        return
    norm.ret_rms.mean = np.float64(state["ret_mean"])
    norm.ret_rms.var = np.float64(state["ret_var"])
    norm.ret_rms.count = float(state["count"])
    returns = np.asarray(state["returns"], dtype=np.float64)
    if returns.shape != (env.num_envs,):
        raise InvalidData(f"the checkpoint has {returns.size} envs, the run {env.num_envs}")
    norm.returns = returns


# --------------------------------------------------------------------------- processes


SPIN_S = 0.03
"""Seconds a worker polls its pipe before blocking (:func:`_next_command`)."""


def _next_command(remote, spin_s: float = SPIN_S):
    """The next message, polled for ``spin_s`` before blocking: on a virtual machine an idle
    CPU is descheduled, and waking it for every step cost about as much as the step itself.
    (With more processes than CPUs, spinning would take their time: it is then skipped.)"""
    if _OVERSUBSCRIBED:
        return remote.recv()
    deadline = time.perf_counter() + spin_s
    while not remote.poll() and time.perf_counter() < deadline:
        pass
    return remote.recv()


_OVERSUBSCRIBED = False
"""Set in each worker (and here) when the processes outnumber the CPUs."""


def _worker(remote, parent_remote, env_fns: CloudpickleWrapper, oversubscribed: bool) -> None:
    """One process: a ``DummyVecEnv`` of its group, driven by commands on the pipe."""
    global _OVERSUBSCRIBED
    _OVERSUBSCRIBED = oversubscribed
    parent_remote.close()
    venv = DummyVecEnv(env_fns.var)
    spin_s = SPIN_S
    try:
        while True:
            cmd, data = _next_command(remote, spin_s)
            spin_s = SPIN_S
            if cmd == "step":
                venv.step_async(data)
                remote.send(venv.step_wait())
            elif cmd == "rollout":
                remote.send(collect_group(venv, *data))
                spin_s = 0.0  # the next rollout comes after PPO's update: leave it the CPU
            elif cmd == "reset":
                seeds, options = data
                venv._seeds, venv._options = list(seeds), list(options)
                obs = venv.reset()
                remote.send((obs, venv.reset_infos))
            elif cmd == "spaces":
                remote.send((venv.observation_space, venv.action_space))
            elif cmd == "get_attr":
                remote.send(venv.get_attr(*data))
            elif cmd == "set_attr":
                remote.send(venv.set_attr(*data))
            elif cmd == "env_method":
                name, args, kwargs, indices = data
                remote.send(venv.env_method(name, *args, indices=indices, **kwargs))
            elif cmd == "is_wrapped":
                remote.send(venv.env_is_wrapped(*data))
            elif cmd == "close":
                break
    except (KeyboardInterrupt, EOFError):
        pass
    finally:
        venv.close()
        remote.close()


class ProcessGroupVecEnv(GroupedEnvs, VecEnv):
    """N envs in P processes, ``N // P`` (or one more) per process: the first group steps in
    this process while the other P − 1 step in worker processes.

    Steps are sent to every worker, the local group is stepped, and the results are gathered in
    env order, so they equal a ``DummyVecEnv``'s of the same envs."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], processes: int,
                 start_method: str = "forkserver") -> None:
        n = len(env_fns)
        self.groups = env_groups(n, processes)
        ctx = mp.get_context(start_method)
        self.remotes, self.processes = [], []
        self.closed = False
        global _OVERSUBSCRIBED
        _OVERSUBSCRIBED = processes > (os.cpu_count() or 1)
        try:
            for group in self.groups[1:]:
                remote, work_remote = ctx.Pipe()
                fns = CloudpickleWrapper([env_fns[i] for i in group])
                args = (work_remote, remote, fns, _OVERSUBSCRIBED)
                process = ctx.Process(target=_worker, args=args, daemon=True)
                process.start()
                work_remote.close()
                self.remotes.append(remote)
                self.processes.append(process)
            self.local = DummyVecEnv([env_fns[i] for i in self.groups[0]])
        except BaseException:
            self.close()
            raise
        super().__init__(n, self.local.observation_space, self.local.action_space)

    def _recv(self, remote) -> Any:
        try:
            return _next_command(remote, spin_s=0.002)
        except (EOFError, ConnectionError):
            self.close()
            raise InvalidData("an environment process died; see its error above") from None

    def _gather(self) -> list:
        return [self._recv(r) for r in self.remotes]

    def step_async(self, actions: np.ndarray) -> None:
        for remote, group in zip(self.remotes, self.groups[1:], strict=True):
            remote.send(("step", actions[group.start:group.stop]))
        self._local_actions = actions[: len(self.groups[0])]

    def step_wait(self):
        self.local.step_async(self._local_actions)
        results = [self.local.step_wait(), *self._gather()]
        obs = concat_obs([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def rollout(self, policy, last_obs: np.ndarray, noise: np.ndarray, n_steps: int) -> list:
        """Every group's ``n_steps`` steps, each where its envs are, the local group's here
        while the workers step theirs (:func:`irpo_train.policy.grouped_rollout.collect_group`; gSDE
        ``noise`` is per env, else per step and env)."""
        for remote, group in zip(self.remotes, self.groups[1:], strict=True):
            remote.send(("rollout", (policy, last_obs[group.start:group.stop],
                                     group_noise(noise, group, policy.sde), n_steps)))
        local = self.groups[0]
        here = collect_group(self.local, policy, last_obs[local.start:local.stop],
                             group_noise(noise, local, policy.sde), n_steps)
        return [here, *self._gather()]

    def reset(self):
        for remote, group in zip(self.remotes, self.groups[1:], strict=True):
            remote.send(("reset", ([self._seeds[i] for i in group],
                                   [self._options[i] for i in group])))
        local = self.groups[0]
        self.local._seeds = [self._seeds[i] for i in local]
        self.local._options = [self._options[i] for i in local]
        results = [(self.local.reset(), self.local.reset_infos), *self._gather()]
        return self._joined_reset(results)

    def _ask(self, cmd: str, make: Callable[[list[int]], tuple], indices) -> list:
        """``cmd`` on every group that holds one of ``indices``, results in env order."""
        wanted = self._get_indices(indices)
        out: list = []
        local = [i for i in wanted if i in self.groups[0]]
        if local:
            out += self._local_call(cmd, make(local)) or []
        asked = []
        for remote, group in zip(self.remotes, self.groups[1:], strict=True):
            mine = [i - group.start for i in wanted if i in group]
            if mine:
                remote.send((cmd, make(mine)))
                asked.append(remote)
        return out + [x for remote in asked for x in (self._recv(remote) or [])]

    def _local_call(self, cmd: str, data: tuple) -> Any:
        if cmd == "env_method":
            name, args, kwargs, indices = data
            return self.local.env_method(name, *args, indices=indices, **kwargs)
        method = self.local.env_is_wrapped if cmd == "is_wrapped" else getattr(self.local, cmd)
        return method(*data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
        if hasattr(self, "local"):
            self.local.close()
