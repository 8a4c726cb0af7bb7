"""PPO checkpoints: a run interrupted and resumed ends exactly where the uninterrupted run does;
a damaged checkpoint is refused."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from irpo_data.base.errors import IntegrityError
from irpo_train.algos.checkpoint import TENSORS_FILE, Checkpointer, episode_seed
from irpo_train.algos.kl_ppo import make_kl_ppo, quiet_logger
from irpo_train.envs.vec_env import normalizer_state
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.task.ppo_config import KLPPOConfig

CONFIG = KLPPOConfig(total_timesteps=1536, value_warmup_steps=256, warmup_mode="separate",
                     n_steps=128, batch_size=64, n_envs=2, normalize_reward=True,
                     learning_rate=1e-3, checkpoint_every=512, seed=3)


class Interrupt(BaseCallback):
    """Ctrl-C at ``at`` env steps."""

    def __init__(self, at: int):
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise KeyboardInterrupt
        return True


def build(folder):
    th.manual_seed(0)
    probe = gym.make("Pendulum-v1")
    init = build_policy(new_spec(probe.observation_space, probe.action_space, net_arch=[16, 16],
                                 use_sde=True))
    venv = VecNormalize(DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1"))] * 2),
                        norm_obs=False, gamma=CONFIG.gamma)
    model = make_kl_ppo(venv, init, CONFIG)
    model.set_logger(quiet_logger())
    checkpointer = Checkpointer(folder, CONFIG.checkpoint_every)
    model.after_update = checkpointer
    return model, checkpointer


def learn(model, callback=None):
    total = model.learn_timesteps(CONFIG.total_timesteps)
    model.learn(total - model.num_timesteps, callback=callback,
                reset_num_timesteps=model.num_timesteps == 0)
    return model


def test_a_resumed_run_equals_the_uninterrupted_run(tmp_path):
    whole, _ = build(tmp_path / "whole")
    learn(whole)

    cut, _ = build(tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt):
        learn(cut, Interrupt(at=1300))  # after the checkpoint at 1024 (a multiple of 512)
    resumed, checkpointer = build(tmp_path / "cut")
    assert checkpointer.resume(resumed)
    assert resumed.num_timesteps == 1024
    learn(resumed)

    assert resumed.num_timesteps == whole.num_timesteps == 1792  # 256 warm-up + 1536
    a, b = whole.policy.state_dict(), resumed.policy.state_dict()
    assert all(th.equal(a[k], b[k]) for k in a)
    assert resumed.kl_history == whole.kl_history
    assert normalizer_state(resumed.env) == normalizer_state(whole.env)


def test_no_checkpoint_means_nothing_to_resume(tmp_path):
    model, checkpointer = build(tmp_path / "none")
    assert not checkpointer.resume(model)


def test_a_damaged_checkpoint_is_refused(tmp_path):
    model, _ = build(tmp_path / "ck")
    with pytest.raises(KeyboardInterrupt):
        learn(model, Interrupt(at=600))
    data = bytearray((tmp_path / "ck" / TENSORS_FILE).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "ck" / TENSORS_FILE).write_bytes(bytes(data))
    fresh, checkpointer = build(tmp_path / "ck")
    with pytest.raises(IntegrityError, match="damaged"):
        checkpointer.resume(fresh)


def test_episode_seeds_differ_by_checkpoint_and_run():
    seeds = {episode_seed(s, i) for s in (0, 1) for i in range(50)}
    assert len(seeds) == 100


def _interrupted(tmp_path):
    model, _ = build(tmp_path / "ck")
    with pytest.raises(KeyboardInterrupt):
        learn(model, Interrupt(at=1300))  # the checkpoint at 1024 is on disk
    return tmp_path / "ck"


def _rewrite_state(folder, **changes):
    import json

    from irpo_train.algos.checkpoint import STATE_FILE

    values = json.loads((folder / STATE_FILE).read_text())
    for key, value in changes.items():
        if value is None:
            values.pop(key)
        else:
            values[key] = value
    (folder / STATE_FILE).write_text(json.dumps(values))


@pytest.mark.parametrize("changes, message", [
    ({"num_timesteps": 10**12}, "claims 1,000,000,000,000 env steps"),
    ({"num_timesteps": 1000}, "claims 1,000 env steps"),
    ({"n_updates": "many"}, "a counter is missing or not a count"),
    ({"python_rng": [3, "x", None]}, "does not fit this run"),
    ({"python_rng": [3, [2**64] * 625, None]}, "does not fit this run"),
    ({"numpy_rng": {"name": "MT19937", "pos": 2**70, "has_gauss": 0,
                    "cached_gaussian": 0.0}}, "does not fit this run"),
    ({"kl_history": None}, "does not fit this run"),
    ({"normalizer": {"ret_mean": 1}}, "does not fit this run"),
])
def test_a_checkpoint_with_forged_or_missing_state_is_one_line(tmp_path, changes, message):
    folder = _interrupted(tmp_path)
    _rewrite_state(folder, **changes)
    fresh, checkpointer = build(folder)
    with pytest.raises(IntegrityError, match=message):
        checkpointer.resume(fresh, fresh.learn_timesteps(CONFIG.total_timesteps))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")  # torch, on the hostile file
def test_a_checkpoint_of_other_shapes_or_not_only_tensors_is_one_line(tmp_path):
    import json
    import pickle

    from irpo_data.base import fsutil
    from irpo_train.algos.checkpoint import STATE_FILE

    folder = _interrupted(tmp_path)
    tensors = th.load(folder / TENSORS_FILE, weights_only=True)
    tensors["policy"]["action_net.weight"] = th.zeros(7, 7)
    th.save(tensors, folder / TENSORS_FILE)
    values = json.loads((folder / STATE_FILE).read_text())
    values["tensors_sha256"] = fsutil.sha256_file(folder / TENSORS_FILE)
    (folder / STATE_FILE).write_text(json.dumps(values))
    fresh, checkpointer = build(folder)
    with pytest.raises(IntegrityError, match="does not fit this run"):
        checkpointer.resume(fresh)

    (folder / TENSORS_FILE).write_bytes(pickle.dumps({"policy": object}))
    values["tensors_sha256"] = fsutil.sha256_file(folder / TENSORS_FILE)
    (folder / STATE_FILE).write_text(json.dumps(values))
    with pytest.raises(IntegrityError, match="holds more than tensors or does not load"):
        checkpointer.resume(fresh)


def test_checkpoint_folder_is_the_same_for_a_task_and_its_name(tmp_path):
    """One run's checkpoint folder, whether the task is given by name or as a Task (a resumed
    run found by one and written by the other would start again from zero)."""
    from types import SimpleNamespace

    from irpo_train.loop.train import ppo_checkpoint_dir, ppo_config
    from irpo_train.task.task import Task

    store = SimpleNamespace(root=tmp_path)
    config = ppo_config("reach", "tuned", total_timesteps=4096)
    by_name = ppo_checkpoint_dir(store, "ab" * 32, "reach", config, 8192, "sample:32")
    assert by_name == ppo_checkpoint_dir(store, "ab" * 32, Task.of("reach"), config, 8192,
                                         "sample:32")
    other = ppo_checkpoint_dir(store, "ab" * 32, "reach", config, 8192, "sample:64")
    assert other != by_name and by_name.parent == tmp_path / "checkpoints"


def test_a_run_checkpointed_before_fused_adam_resumes_with_it_off(tmp_path):
    """A checkpoint's key leaves out a setting at what the runs before it did: a config class
    without ``fused_adam`` (the runs checkpointed then) keys like ``fused_adam = false``."""
    import dataclasses
    from types import SimpleNamespace

    from irpo_train.loop.train import ppo_checkpoint_dir, ppo_config

    store = SimpleNamespace(root=tmp_path)
    config = ppo_config("reach", "tuned", total_timesteps=4096)
    assert config.fused_adam is True
    fields = [(f.name, f.type, dataclasses.field(default=getattr(config, f.name)))
              for f in dataclasses.fields(config) if f.name != "fused_adam"]
    before = dataclasses.make_dataclass("ConfigBefore", fields)()
    key = lambda c: ppo_checkpoint_dir(store, "ab" * 32, "reach", c, 8192, "sample:32")  # noqa: E731
    assert key(before) == key(dataclasses.replace(config, fused_adam=False)) != key(config)
