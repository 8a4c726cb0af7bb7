"""Evaluate a policy: success rate, return and length over goals × seeds.

One episode per (goal, seed) pair, goals outermost, run by the rollout recorder's episode loop
(:func:`irpo_train.rollouts.rollout.run_episode`): ``env.reset(seed=seed, options={"goal": goal})``
(no options when ``goals`` is None), then steps until the environment terminates or truncates.
Success is the ``is_success`` entry of the final step's ``info``, as SB3's ``evaluate_policy`` and
Monitor read it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from irpo_data.base.errors import InvalidData
from irpo_train.policy.spaces import check_sorted
from irpo_train.rollouts.metrics import summarise
from irpo_train.rollouts.rollout import PolicyActor, run_episode

Policy = BasePolicy | Callable[[Any], np.ndarray]


def evaluate(
    policy: Policy,
    env_factory: Callable[[], gym.Env],
    goals: np.ndarray | None,
    seeds: Sequence[int],
    deterministic: bool = True,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Roll out ``policy`` once per (goal, seed) and summarise.

    :param policy: an SB3 policy (fed the flattened observation, :mod:`irpo_train.policy.spaces`) or
        any callable from the environment's raw observation to an action (a demonstrator, say).
    :param env_factory: makes the environment; called once, closed at the end.
    :param goals: ``(G, goal_dim)`` goals passed as ``options={"goal": g}``, or None.
    :param seeds: reset seeds; every goal is run with every seed.
    :param max_steps: optional cap on an episode's length (the environment's TimeLimit otherwise).
    :return: :func:`summarise`'s figures and the per-episode lists ``returns``, ``lengths``,
        ``successes``.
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
        if isinstance(policy, BasePolicy):
            if isinstance(env.observation_space, spaces.Dict):
                check_sorted(env.observation_space)
            actor: Any = PolicyActor(policy, deterministic)
        else:
            actor = policy
        episodes = []
        for goal in goal_list:
            for seed in seeds:
                ep = run_episode(env, actor, goal, seed, max_steps=max_steps)
                if ep is None:
                    raise InvalidData(f"the state became non-finite (goal {goal}, seed {seed})")
                episodes.append(ep)
    finally:
        env.close()
    return summarise(episodes) | {
        "returns": [float(np.sum(e.reward, dtype=np.float64)) for e in episodes],
        "lengths": [e.length for e in episodes],
        "successes": [None if e.success is None else bool(e.success) for e in episodes],
    }
