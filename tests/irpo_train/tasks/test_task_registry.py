"""make_env / make_demonstrator: names, registration, errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import irpo_train.tasks as tasks
from irpo_data.base.errors import UnknownTask
from irpo_data.task.card import list_tasks, load_task


def test_import_registers_both_envs() -> None:
    assert "irpo/Reach-v0" in gym.registry
    assert "irpo/Attitude-v0" in gym.registry
    assert gym.spec("irpo/Reach-v0").max_episode_steps == 50
    assert gym.spec("irpo/Attitude-v0").max_episode_steps == 400


def test_task_cards_name_the_registered_envs() -> None:
    for task in ("reach", "attitude", "halfcheetah", "hopper"):
        card = load_task(task)
        assert tasks.TASK_ENVS[task] == card.env_id
        assert gym.spec(card.env_id).max_episode_steps == card.raw["max_episode_steps"]


@pytest.mark.parametrize("task,obs_shape", [("halfcheetah", (17,)), ("hopper", (11,))])
def test_mujoco_tasks(task: str, obs_shape: tuple[int, ...], tmp_path, monkeypatch) -> None:
    pytest.importorskip("mujoco")
    monkeypatch.chdir(tmp_path)  # MuJoCo 4 writes a deprecation warning to ./MUJOCO_LOG.TXT
    env = tasks.make_env(task)
    obs, _ = env.reset(seed=0)
    assert obs.shape == obs_shape
    assert env.spec.id in ("HalfCheetah-v5", "Hopper-v5")
    env.close()


def test_unknown_task_lists_the_known_ones() -> None:
    with pytest.raises(UnknownTask) as e:
        tasks.make_env("pendulum")
    for name in list_tasks():
        assert name in str(e.value)
    with pytest.raises(UnknownTask, match="reach"):
        tasks.make_demonstrator("pendulum")


def test_demonstrator_errors() -> None:
    with pytest.raises(UnknownTask, match="imported data"):
        tasks.make_demonstrator("hopper")
    with pytest.raises(UnknownTask, match="pid"):
        tasks.make_demonstrator("reach", "human")


@pytest.mark.parametrize("task,action_dim", [("reach", 3), ("attitude", 4)])
def test_demonstrator_gives_float32_actions_in_the_action_space(task: str, action_dim: int
                                                                ) -> None:
    env = tasks.make_env(task)
    pilot = tasks.make_demonstrator(task)
    obs, _ = env.reset(seed=3)
    pilot.reset()
    for _ in range(5):
        action = pilot(obs)
        assert action.dtype == np.float32 and action.shape == (action_dim,)
        assert env.action_space.contains(action)
        obs, *_ = env.step(action)
    env.close()
