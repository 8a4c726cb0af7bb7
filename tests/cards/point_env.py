"""A small goal-conditioned env that no built-in card covers: a point in the unit cube flown to
a goal, for the tests of task cards of one's own (``tests/cards/point.toml``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PointEnv(gym.Env):
    """Position p in [-1, 1]^3, action a in [-1, 1]^3, p <- clip(p + 0.25 a); success within
    0.1 of the goal; reward -1 per step."""

    def __init__(self) -> None:
        box = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.observation_space = gym.spaces.Dict(
            {"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.p = np.zeros(3, np.float32)
        self.goal = np.zeros(3, np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.p = self.np_random.uniform(-0.1, 0.1, 3).astype(np.float32)
        goal = (options or {}).get("goal")
        self.goal = (np.asarray(goal, np.float32) if goal is not None
                     else self.np_random.uniform(-1, 1, 3).astype(np.float32))
        return self._obs(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), -1, 1)
        self.p = np.clip(self.p + 0.25 * a, -1, 1).astype(np.float32)
        success = bool(np.linalg.norm(self.p - self.goal) < 0.1)
        return self._obs(), -1.0, success, False, {"is_success": success}

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.p.copy(), "achieved_goal": self.p.copy(),
                "desired_goal": self.goal.copy()}


class PointController:
    """The imperfect demonstrator: a P controller of gain 2."""

    def reset(self) -> None:
        pass

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.clip(2.0 * (obs["desired_goal"] - obs["achieved_goal"]), -1, 1).astype(
            np.float32)
