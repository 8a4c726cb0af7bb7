"""The paper's four tasks as Gymnasium environments, and their demonstrators.

Importing this package registers ``irpo/Reach-v0`` (:mod:`irpo_train.tasks.reach`, 50 steps) and
``irpo/Attitude-v0`` (:mod:`irpo_train.tasks.attitude`, 400 steps) with Gymnasium.

``make_env(task)`` builds the env of a task name — "reach", "attitude", "halfcheetah" (Gymnasium's
``HalfCheetah-v5``), "hopper" (``Hopper-v5``) — with its time limit; ``make_demonstrator(task)``
the task's demonstrator D_E: an object with ``reset()`` (call at each episode start) and
``__call__(obs) -> action`` (float32). The goal-conditioned envs take
``reset(options={"goal": g})`` and put ``is_success`` in every step's info.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from irpo_data.errors import UnknownTask
from irpo_data.goals import list_tasks

REACH_ID = "irpo/Reach-v0"
ATTITUDE_ID = "irpo/Attitude-v0"

TASK_ENVS: dict[str, str] = {
    "reach": REACH_ID,
    "attitude": ATTITUDE_ID,
    "halfcheetah": "HalfCheetah-v5",
    "hopper": "Hopper-v5",
}
"""Task name → Gymnasium id."""


class Demonstrator(Protocol):
    """What :func:`make_demonstrator` returns."""

    def reset(self) -> None: ...

    def __call__(self, obs: Any) -> np.ndarray: ...


DEMONSTRATORS: dict[str, dict[str, str]] = {
    "reach": {"pid": "irpo_train.tasks.reach:ReachP"},
    "attitude": {"pid": "irpo_train.tasks.attitude:AttitudePID"},
}
"""Task name → demonstrator name → class (imported when asked for, so that importing this package
loads neither PyBullet nor JSBSim). The MuJoCo tasks' D_E is imported data (D4RL)."""


def _register() -> None:
    # max_episode_steps: reach.MAX_EPISODE_STEPS and attitude.MAX_EPISODE_STEPS (the task cards'
    # max_episode_steps), written out so that registering imports neither simulator.
    if REACH_ID not in gym.registry:
        gym.register(REACH_ID, entry_point="irpo_train.tasks.reach:ReachEnv",
                     max_episode_steps=50)
    if ATTITUDE_ID not in gym.registry:
        gym.register(ATTITUDE_ID, entry_point="irpo_train.tasks.attitude:AttitudeEnv",
                     max_episode_steps=400)


_register()


def _unknown(task: str) -> UnknownTask:
    if task in list_tasks():
        return UnknownTask(f"task {task!r} has a task card but no environment here; tasks with "
                           f"one: {', '.join(sorted(TASK_ENVS))}")
    return UnknownTask(f"unknown task {task!r}; known tasks: {', '.join(list_tasks()) or 'none'}")


def make_env(task: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` of the task's env id (``TASK_ENVS``), keyword arguments passed on."""
    if task not in TASK_ENVS:
        raise _unknown(task)
    return gym.make(TASK_ENVS[task], **kwargs)


def make_demonstrator(task: str, name: str = "pid") -> Demonstrator:
    """A fresh demonstrator ``name`` of ``task`` (``DEMONSTRATORS``)."""
    if task not in DEMONSTRATORS:
        if task in TASK_ENVS:
            raise UnknownTask(f"task {task!r} has no built-in demonstrator (its demonstrations are "
                              f"imported data); tasks with one: {', '.join(sorted(DEMONSTRATORS))}")
        raise _unknown(task)
    if name not in DEMONSTRATORS[task]:
        raise UnknownTask(f"unknown demonstrator {name!r} for task {task!r}; known: "
                          f"{', '.join(sorted(DEMONSTRATORS[task]))}")
    module, _, attr = DEMONSTRATORS[task][name].partition(":")
    return getattr(importlib.import_module(module), attr)()


__all__ = ["TASK_ENVS", "DEMONSTRATORS", "Demonstrator", "make_env", "make_demonstrator"]
