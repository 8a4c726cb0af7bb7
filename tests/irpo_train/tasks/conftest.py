"""Shared helpers of the task tests: fly a demonstrator to goals."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from irpo_train.tasks import make_demonstrator, make_env


def fly_demonstrator(task: str, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """(success, length, termination) of the task's PID on each goal, one env for all."""
    env, pilot = make_env(task), make_demonstrator(task, "pid")
    success, length, termination = [], [], []
    for goal in np.asarray(goals, np.float64):
        obs, _ = env.reset(seed=0, options={"goal": goal})
        pilot.reset()
        t, terminated, truncated, info = 0, False, False, {}
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(pilot(obs))
            t += 1
        success.append(bool(info["is_success"]))
        length.append(t)
        termination.append(info.get("termination"))
    env.close()
    return np.array(success), np.array(length), termination


@pytest.fixture
def fly() -> Callable[[str, np.ndarray], tuple[np.ndarray, np.ndarray, list]]:
    return fly_demonstrator
