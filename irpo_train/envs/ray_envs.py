"""KL-PPO's env groups as Ray actors: N envs in A actors, one actor per group, one call per
rollout (``--executor ray`` of ``train ppo`` and ``cycle``).

:class:`RayGroupVecEnv` is :class:`irpo_train.envs.vec_env.ProcessGroupVecEnv` with every group in
an actor instead of a worker process (the calling process steps none: on a cluster it may be a
laptop). The groups are the same contiguous ranges of envs, env i is seeded ``seed + i`` by SB3
whichever actor holds it, and each rollout is one call per actor that runs the group's whole
rollout with the NumPy policy (:func:`irpo_train.policy.grouped_rollout.collect_group`), so a run
gives the same numbers as with local process groups, for any number of actors.

An actor is never restarted: a lost one (its node gone, its process killed) ends the run with
:class:`irpo_train.envs.ray_cluster.WorkerLost`, and the run resumes from its last checkpoint.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

from irpo_train.envs.env_groups import GroupedEnvs, concat_obs, env_groups, group_noise
from irpo_train.envs.ray_cluster import WorkerLost, check_cpus, connect, get
from irpo_train.policy.grouped_rollout import GroupRollout, collect_group

_NAMES = itertools.count()


class EnvGroup:
    """One actor's envs: a ``DummyVecEnv`` of its group, answering the commands a process
    group's worker answers."""

    def __init__(self, env_fns: CloudpickleWrapper) -> None:
        torch.set_num_threads(1)
        self.venv = DummyVecEnv(env_fns.var)

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        return self.venv.observation_space, self.venv.action_space

    def step(self, actions: np.ndarray):
        self.venv.step_async(actions)
        return self.venv.step_wait()

    def rollout(self, policy, last_obs: np.ndarray, noise: np.ndarray, n_steps: int
                ) -> GroupRollout:
        return collect_group(self.venv, policy, last_obs, noise, n_steps)

    def reset(self, seeds: list, options: list):
        self.venv._seeds, self.venv._options = list(seeds), list(options)
        obs = self.venv.reset()
        return obs, self.venv.reset_infos

    def get_attr(self, name: str, indices: list[int]) -> list:
        return self.venv.get_attr(name, indices)

    def set_attr(self, name: str, value: Any, indices: list[int]) -> None:
        self.venv.set_attr(name, value, indices)

    def env_method(self, name: str, args: tuple, kwargs: dict, indices: list[int]) -> list:
        return self.venv.env_method(name, *args, indices=indices, **kwargs)

    def is_wrapped(self, wrapper_class: type, indices: list[int]) -> list[bool]:
        return self.venv.env_is_wrapped(wrapper_class, indices)

    def close(self) -> None:
        self.venv.close()

    def node(self) -> tuple[str, int]:
        """(the node's id, this actor's pid): where the group steps."""
        import ray

        return ray.get_runtime_context().get_node_id(), os.getpid()


def _writable(part: GroupRollout) -> GroupRollout:
    """``part`` with arrays of its own: Ray hands large arrays back read-only, from its object
    store, and PPO's buffer code writes into some of them."""
    for name, value in vars(part).items():
        if isinstance(value, np.ndarray) and not value.flags.writeable:
            setattr(part, name, value.copy())
    return part


class RayGroupVecEnv(GroupedEnvs, VecEnv):
    """N envs in A Ray actors, ``N // A`` (or one more) per actor, the groups of
    :class:`irpo_train.envs.vec_env.ProcessGroupVecEnv`. Each actor takes one CPU; the actors are
    spread over the cluster's nodes where they fit (Ray's ``SPREAD``)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], actors: int) -> None:
        self.groups = env_groups(len(env_fns), actors)
        self.actors: list = []
        self.closed = False
        self.ray = ray = connect(actors)
        check_cpus(ray, actors, f"{actors} env group{'s' * (actors != 1)}")
        remote = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(EnvGroup)
        run = f"envs-{os.getpid()}-{next(_NAMES)}"
        try:
            for g, group in enumerate(self.groups):
                fns = CloudpickleWrapper([env_fns[i] for i in group])
                self.actors.append(remote.options(name=f"{run}-{g}",
                                                  scheduling_strategy="SPREAD").remote(fns))
            obs_space, action_space = self._gather([self.actors[0].spaces.remote()], [0])[0]
        except BaseException:
            self.close()
            raise
        super().__init__(len(env_fns), obs_space, action_space)

    def _gather(self, refs: list, groups: Sequence[int] | None = None) -> list:
        """Each ref's result, in order (``groups``: the group of each; default all); a lost
        actor closes the others and raises :class:`WorkerLost` naming its group."""
        groups = range(len(refs)) if groups is None else groups
        try:
            return [get(self.ray, ref, self._describe(g)) for ref, g in zip(refs, groups,
                                                                           strict=True)]
        except WorkerLost:
            self.close()
            raise

    def _describe(self, g: int) -> str:
        group = self.groups[g]
        return f"the Ray actor of env group {g} (envs {group.start}-{group.stop - 1})"

    def nodes(self) -> list[tuple[str, int]]:
        """(node id, pid) of each group's actor."""
        return self._gather([a.node.remote() for a in self.actors])

    def step_async(self, actions: np.ndarray) -> None:
        self._stepping = [a.step.remote(actions[g.start:g.stop])
                          for a, g in zip(self.actors, self.groups, strict=True)]

    def step_wait(self):
        results = self._gather(self._stepping)
        obs = concat_obs([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        return obs, rewards, dones, [info for r in results for info in r[3]]

    def rollout(self, policy, last_obs: np.ndarray, noise: np.ndarray, n_steps: int) -> list:
        """Every group's ``n_steps`` steps, one call to each actor, the policy sent once
        (:func:`irpo_train.policy.grouped_rollout.collect_group`; gSDE ``noise`` is per env, else
        per step and env)."""
        shared = self.ray.put(policy)
        refs = [a.rollout.remote(shared, last_obs[g.start:g.stop],
                                 group_noise(noise, g, policy.sde), n_steps)
                for a, g in zip(self.actors, self.groups, strict=True)]
        return [_writable(part) for part in self._gather(refs)]

    def reset(self):
        refs = [a.reset.remote([self._seeds[i] for i in g], [self._options[i] for i in g])
                for a, g in zip(self.actors, self.groups, strict=True)]
        results = self._gather(refs)
        return self._joined_reset(results)

    def _ask(self, cmd: str, make: Callable[[list[int]], tuple], indices) -> list:
        """``cmd`` on every group that holds one of ``indices``, results in env order."""
        wanted = self._get_indices(indices)
        refs, asked = [], []
        for g, (actor, group) in enumerate(zip(self.actors, self.groups, strict=True)):
            mine = [i - group.start for i in wanted if i in group]
            if mine:
                refs.append(getattr(actor, cmd).remote(*make(mine)))
                asked.append(g)
        return [x for result in self._gather(refs, asked) for x in (result or [])]

    def close(self) -> None:
        """Close each actor's envs (10 s at most) and end the actors."""
        if self.closed:
            return
        self.closed = True
        closing = [a.close.remote() for a in self.actors]
        if closing:
            self.ray.wait(closing, num_returns=len(closing), timeout=10)
        for actor in self.actors:
            try:
                self.ray.kill(actor)
            except Exception:  # noqa: BLE001 - already gone
                pass
