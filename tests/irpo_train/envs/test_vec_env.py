"""Training envs: N envs over P processes give the same numbers as one process, runs are
deterministic for a seed, and the reward normaliser's statistics travel as plain JSON."""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from irpo_data.base.errors import InvalidData
from irpo_train.algos.kl_ppo import make_kl_ppo, quiet_logger
from irpo_train.envs.vec_env import (
    ProcessGroupVecEnv,
    make_training_env,
    normalizer_state,
    restore_normalizer,
)
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.task.ppo_config import KLPPOConfig


def pendulum() -> gym.Env:
    return Monitor(gym.make("Pendulum-v1"))


def envs(n: int, processes: int):
    fns = [functools.partial(pendulum) for _ in range(n)]
    return DummyVecEnv(fns) if processes == 1 else ProcessGroupVecEnv(fns, processes)


def trace(venv, steps: int = 230) -> list[np.ndarray]:
    """Observations, rewards and dones of ``steps`` seeded random steps (one auto-reset)."""
    venv.seed(7)
    out = [venv.reset()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, rewards, dones, infos = venv.step(rng.uniform(-2, 2, (venv.num_envs, 1)))
        out += [obs, rewards, dones]
    venv.close()
    return out


def test_process_groups_step_like_one_process():
    one, two, three = trace(envs(5, 1)), trace(envs(5, 2)), trace(envs(5, 3))
    assert all(np.array_equal(a, b) and np.array_equal(a, c)
               for a, b, c in zip(one, two, three, strict=True))
    assert any(d.any() for d in one[3::3])  # the trace crosses an episode end


def test_process_groups_answer_env_queries_in_env_order():
    venv = envs(4, 2)
    try:
        assert venv.get_attr("spec")[0].id == "Pendulum-v1"
        assert venv.env_is_wrapped(Monitor) == [True] * 4
        venv.set_attr("marker", 5, indices=[1, 3])
        assert venv.env_method("get_wrapper_attr", "marker", indices=[1, 3]) == [5, 5]
    finally:
        venv.close()


def pendulum_policy():
    th.manual_seed(0)
    env = gym.make("Pendulum-v1")
    return build_policy(new_spec(env.observation_space, env.action_space, net_arch=[16, 16],
                                 use_sde=True))


def train(n_envs: int, processes: int, seed: int = 0) -> dict:
    config = KLPPOConfig(total_timesteps=1024, value_warmup_steps=0, n_steps=128,
                         batch_size=64, n_envs=n_envs, env_processes=processes, seed=seed)
    venv = VecNormalize(envs(n_envs, processes), norm_obs=False, gamma=config.gamma)
    model = make_kl_ppo(venv, pendulum_policy(), config)
    model.set_logger(quiet_logger())
    model.learn(model.learn_timesteps(config.total_timesteps))
    venv.close()
    return model.policy.state_dict()


def test_vectorised_kl_ppo_is_deterministic_for_a_seed_and_any_process_count():
    a, b, c = train(4, 1), train(4, 1), train(4, 2)
    assert all(th.equal(a[k], b[k]) and th.equal(a[k], c[k]) for k in a)
    d = train(4, 1, seed=1)
    assert not all(th.equal(a[k], d[k]) for k in a)


def test_normalizer_state_is_json_and_round_trips():
    venv = VecNormalize(envs(2, 1), norm_obs=False, gamma=0.98)
    venv.reset()
    for _ in range(50):
        venv.step(np.ones((2, 1)))
    state = normalizer_state(venv)
    json.dumps(state, allow_nan=False)
    other = VecNormalize(envs(2, 1), norm_obs=False, gamma=0.98)
    restore_normalizer(other, state)
    assert normalizer_state(other) == state
    assert normalizer_state(envs(2, 1)) is None
    with pytest.raises(InvalidData, match="reward normalisation"):
        restore_normalizer(envs(2, 1), state)


def test_bad_process_counts_are_refused():
    with pytest.raises(InvalidData, match="between 1 and"):
        make_training_env("reach", 2, 3)
    with pytest.raises(InvalidData, match="env_processes"):
        KLPPOConfig(n_envs=2, env_processes=3)


def test_training_goals_come_from_the_goal_set_and_follow_the_seed():
    from irpo_data.task.card import load_task
    from irpo_train.envs.vec_env import task_env

    centres = load_task("reach").grid.centers(np.array([5, 700, 4000])).astype(np.float32)
    env = task_env("reach", centres)
    drawn = []
    for seed in (1, None, None, 2, None, 1):
        env.reset(seed=seed)
        drawn.append(env.unwrapped.task.goal.astype(np.float32))
    env.close()
    assert all(any(np.allclose(g, c) for c in centres) for g in drawn)
    assert np.allclose(drawn[0], drawn[5])  # the same seed, the same goal
    assert len({tuple(g) for g in drawn}) > 1


def test_training_goals_are_refused_for_a_single_goal_task(tmp_path):
    import irpo_data
    from irpo_train.task.task import Task

    irpo_data.init_store(tmp_path / "s")
    with pytest.raises(InvalidData, match="one goal"):
        Task.of("hopper").goal_centres("sample:4", 0)


class Ends(gym.Env):
    """A toy env: episode ``k`` terminates at step 3, a success when ``k`` is even; or it runs
    to a TimeLimit of 10 with ``long``. Reward −0.5 per step."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self, long: bool = False) -> None:
        self.long, self.k, self.t = long, -1, 0

    def reset(self, *, seed=None, options=None):
        self.k, self.t = self.k + 1, 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t == 3 and not self.long
        return np.zeros(1, np.float32), -0.5, end, False, {"is_success": end and self.k % 2 == 0}


def test_a_failure_is_charged_for_its_steps_left_and_nothing_else_is():
    from gymnasium.wrappers import TimeLimit

    from irpo_train.envs.vec_env import FailurePenalty

    def rewards(env) -> list[float]:
        env.reset()
        out, done = [], False
        while not done:
            _, r, terminated, truncated, _ = env.step(np.zeros(1))
            out.append(r)
            done = terminated or truncated
        return out

    env = FailurePenalty(Ends(), -1.0, 0.9, limit=10)
    left = sum(-1.0 * 0.9 ** i for i in range(7))        # 7 steps left, discounted
    success, failure, success_again = rewards(env), rewards(env), rewards(env)
    assert success == success_again == [-0.5] * 3        # a success: as it was
    assert failure[:2] == [-0.5, -0.5] and np.isclose(failure[2], -0.5 + left)
    undiscounted = FailurePenalty(Ends(), -2.0, 1.0, limit=10)
    rewards(undiscounted)
    assert np.isclose(rewards(undiscounted)[2], -0.5 - 2.0 * 7)
    truncated = FailurePenalty(TimeLimit(Ends(long=True), 10), -1.0, 0.9, limit=10)
    assert rewards(truncated) == [-0.5] * 10             # the time limit is not a failure
    for bad in (float("nan"), 0.0, 1.0):
        with pytest.raises(InvalidData, match="failure penalty needs a finite negative"):
            FailurePenalty(Ends(), bad, 0.9, 10)


def test_the_failure_penalty_reaches_every_training_env_with_the_runs_gamma():
    from irpo_train.envs.vec_env import FailurePenalty

    venv = make_training_env("reach", 3, 2, gamma=0.95, failure_penalty=-1.0)
    try:
        assert venv.env_is_wrapped(FailurePenalty) == [True] * 3
        assert venv.get_attr("gamma") == [0.95] * 3
        assert venv.get_attr("limit") == [50] * 3
    finally:
        venv.close()
    plain = make_training_env("reach", 2, 1)
    assert plain.env_is_wrapped(FailurePenalty) == [False] * 2
    plain.close()
    for bad in (float("inf"), "-1", True, 0, 0.5):
        with pytest.raises(InvalidData, match="failure_penalty must be None or a finite"):
            KLPPOConfig(failure_penalty=bad)
