"""evaluate(): episodes over goals × seeds, success from info, SB3 policies and plain callables."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from irpo_data.base.errors import InvalidData
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.rollouts.evaluate import evaluate


class PointGoalEnv(gym.Env):
    """A point on a line moves by 0.1·a toward a goal; success within 0.05; 10 steps at most."""

    def __init__(self, max_steps: int = 10):
        box = spaces.Box(-2, 2, (1,), np.float32)
        self.observation_space = spaces.Dict(
            {"observation": box, "achieved_goal": box, "desired_goal": box}
        )
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)
        self.max_steps = max_steps

    def _obs(self):
        pos = np.array([self.pos], np.float32)
        return {
            "observation": pos,
            "achieved_goal": pos.copy(),
            "desired_goal": np.array([self.goal], np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = float(self.np_random.uniform(-0.01, 0.01))
        self.goal = float((options or {}).get("goal", [1.0])[0])
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.pos += 0.1 * float(np.clip(action, -1, 1)[0])
        self.t += 1
        success = abs(self.pos - self.goal) < 0.05
        info = {"is_success": success}
        return self._obs(), -abs(self.pos - self.goal), success, self.t >= self.max_steps, info


def p_controller(obs):
    return np.clip(5.0 * (obs["desired_goal"] - obs["achieved_goal"]), -1, 1)


def test_callable_over_goals_and_seeds():
    goals = np.array([[0.5], [-0.3], [1.9]], np.float32)  # 1.9 is out of reach in 10 steps
    result = evaluate(p_controller, PointGoalEnv, goals, seeds=[0, 1])
    assert result["episodes"] == 6
    assert result["successes"] == [True, True, True, True, False, False]
    assert result["success_rate"] == pytest.approx(4 / 6)
    assert result["lengths"] == [5, 5, 4, 4, 10, 10]
    assert result["length_mean"] == pytest.approx(np.mean(result["lengths"]))
    assert result["return_std"] == pytest.approx(np.std(result["returns"]))


def test_sb3_policy_sees_the_flattened_observation():
    env = PointGoalEnv()
    flat = spaces.flatten_space(env.observation_space)  # achieved_goal, desired_goal, observation
    th.manual_seed(0)
    policy = build_policy(new_spec(flat, env.action_space, net_arch=[], use_sde=False))
    with th.no_grad():  # the policy's mean action = 5 · (desired_goal − achieved_goal)
        policy.action_net.weight.copy_(th.tensor([[-5.0, 5.0, 0.0]]))
        policy.action_net.bias.zero_()
    goals = np.array([[0.5], [-0.3]], np.float32)
    result = evaluate(policy, PointGoalEnv, goals, seeds=[0])
    assert result["success_rate"] == 1.0
    by_hand = evaluate(p_controller, PointGoalEnv, goals, seeds=[0])
    assert result["lengths"] == by_hand["lengths"]
    assert result["returns"] == pytest.approx(by_hand["returns"], rel=1e-6)


def test_pendulum_without_goals_or_success():
    env = gym.make("Pendulum-v1")
    th.manual_seed(0)
    policy = build_policy(
        new_spec(env.observation_space, env.action_space, net_arch=[8], use_sde=True)
    )
    result = evaluate(policy, lambda: gym.make("Pendulum-v1"), None, seeds=[0, 1, 2])
    assert result["episodes"] == 3 and result["success_rate"] is None
    assert result["length_mean"] == 200 and result["length_std"] == 0
    again = evaluate(policy, lambda: gym.make("Pendulum-v1"), None, seeds=[0, 1, 2])
    assert again["returns"] == result["returns"]  # deterministic actions, seeded resets
    noisy = evaluate(policy, lambda: gym.make("Pendulum-v1"), None, seeds=[0], deterministic=False)
    assert noisy["returns"] != result["returns"][:1]


def test_max_steps_caps_episodes():
    result = evaluate(lambda obs: np.zeros(1), PointGoalEnv, None, seeds=[0], max_steps=7)
    assert result["lengths"] == [7]


@pytest.mark.parametrize("goals, seeds", [(None, []), (np.zeros((0, 1)), [0]), (np.zeros(3), [0])])
def test_bad_arguments_raise_invalid_data(goals, seeds):
    with pytest.raises(InvalidData):
        evaluate(p_controller, PointGoalEnv, goals, seeds)


def test_the_summary_tells_failures_from_time_limits():
    import numpy as np

    from irpo_data import Episode
    from irpo_train.rollouts.metrics import summarise

    def episode(steps: int, terminated: bool, success: bool | None) -> Episode:
        ends = np.zeros(steps, bool)
        ends[-1] = terminated
        return Episode(obs=np.zeros((steps + 1, 2), np.float32),
                       action=np.zeros((steps, 1), np.float32), reward=-np.ones(steps),
                       terminated=ends, truncated=~ends & (np.arange(steps) == steps - 1),
                       success=success)

    ran = [episode(3, True, True), episode(5, True, False), episode(9, False, False)]
    summary = summarise(ran, tried=4)  # one more was tried and dropped
    assert (summary["success_rate"], summary["failure_rate"]) == (0.25, 0.25)
    assert summary["length_mean"] == np.mean([3, 5, 9]) and summary["tried"] == 4
    silent = summarise([episode(4, True, None)])
    assert silent["success_rate"] is None and silent["failure_rate"] is None
