"""Evaluate a policy: success rate, return and length over goals × seeds.

One episode per (goal, seed) pair, goals outermost. An episode starts with
``env.reset(seed=seed, options={"goal": goal})`` (no options when ``goals`` is None) and ends when
the environment terminates or truncates. Success is the ``is_success`` entry of the final step's
``info``, as SB3's ``evaluate_policy`` and Monitor read it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from irpo_data.errors import InvalidData
from irpo_train.spaces import check_sorted, flatten_obs

Policy = BasePolicy | Callable[[Any], np.ndarray]


def _actor(policy: Policy, env: gym.Env, deterministic: bool) -> Callable[[Any], np.ndarray]:
    """obs → action. SB3 policies see the flat layout; plain callables see the raw observation."""
    if not isinstance(policy, BasePolicy):
        return lambda obs: np.asarray(policy(obs))
    flat = isinstance(env.observation_space, spaces.Dict)
    if flat:
        check_sorted(env.observation_space)

    def act(obs: Any) -> np.ndarray:
        action, _ = policy.predict(flatten_obs(obs) if flat else obs, deterministic=deterministic)
        return action

    return act


def evaluate(
    policy: Policy,
    env_factory: Callable[[], gym.Env],
    goals: np.ndarray | None,
    seeds: Sequence[int],
    deterministic: bool = True,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Roll out ``policy`` once per (goal, seed) and summarise.

    :param policy: an SB3 policy (fed the flattened observation, :mod:`irpo_train.spaces`) or any
        callable from the environment's raw observation to an action (a demonstrator, say).
    :param env_factory: makes the environment; called once, closed at the end.
    :param goals: ``(G, goal_dim)`` goals passed as ``options={"goal": g}``, or None.
    :param seeds: reset seeds; every goal is run with every seed.
    :param max_steps: optional cap on an episode's length (the environment's TimeLimit otherwise).
    :return: ``success_rate`` (None if the env never reports ``is_success``), ``return_mean``,
        ``return_std``, ``length_mean``, ``length_std``, ``episodes``, and the per-episode lists
        ``returns``, ``lengths``, ``successes``.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise InvalidData("evaluate needs at least one seed")
    goal_list: list[np.ndarray | None] = [None]
    if goals is not None:
        goals = np.asarray(goals, dtype=np.float32)
        if goals.ndim != 2 or len(goals) == 0:
            raise InvalidData(f"goals must be a non-empty (G, goal_dim) array, got {goals.shape}")
        goal_list = list(goals)

    env = env_factory()
    try:
        act = _actor(policy, env, deterministic)
        reset_noise = (
            isinstance(policy, BasePolicy)
            and getattr(policy, "use_sde", False)
            and not deterministic
        )
        returns, lengths, successes = [], [], []
        for goal in goal_list:
            for seed in seeds:
                options = None if goal is None else {"goal": goal}
                obs, info = env.reset(seed=seed, options=options)
                if reset_noise:
                    policy.reset_noise()  # type: ignore[union-attr]
                total, steps, done = 0.0, 0, False
                while not done and (max_steps is None or steps < max_steps):
                    obs, reward, terminated, truncated, info = env.step(act(obs))
                    total += float(reward)
                    steps += 1
                    done = terminated or truncated
                returns.append(total)
                lengths.append(steps)
                successes.append(bool(info["is_success"]) if "is_success" in info else None)
    finally:
        env.close()

    reported = [s for s in successes if s is not None]
    return {
        "success_rate": float(np.mean(reported)) if reported else None,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "length_mean": float(np.mean(lengths)),
        "length_std": float(np.std(lengths)),
        "episodes": len(returns),
        "returns": returns,
        "lengths": lengths,
        "successes": successes,
    }
