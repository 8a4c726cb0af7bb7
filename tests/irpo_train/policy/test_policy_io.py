"""Policy artifacts: save → load gives the same policy; a damaged one is refused in one line."""

from __future__ import annotations

import hashlib
import io
import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from irpo_data.base.errors import IntegrityError, InvalidData
from irpo_train.algos.bc import train_bc
from irpo_train.algos.kl_ppo import make_kl_ppo
from irpo_train.policy.policy_io import (
    META_FILE,
    WEIGHTS_FILE,
    build_policy,
    load_policy,
    new_spec,
    policy_spec,
    read_policy_record,
    save_policy,
)
from irpo_train.task.bc_config import BCConfig
from irpo_train.task.ppo_config import KLPPOConfig

OBS = spaces.Box(-np.inf, np.inf, (4,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def bc_policy(use_sde: bool = True, normalize_obs: bool = True):
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(400, 4)) * 20 + 100).astype(np.float32)
    actions = np.tanh((obs[:, :2] - 100) / 20).astype(np.float32)
    config = BCConfig(epochs=2, net_arch=[16, 16], use_sde=use_sde, normalize_obs=normalize_obs)
    return train_bc(obs, actions, OBS, ACT, config)[0], obs


@pytest.mark.parametrize("use_sde, normalize_obs", [(True, True), (False, False), (True, False)])
def test_save_load_reproduces_deterministic_actions(tmp_path, use_sde, normalize_obs):
    policy, obs = bc_policy(use_sde, normalize_obs)
    save_policy(policy, tmp_path / "pi", {"trained_on": "v3", "epochs": 2})
    loaded = load_policy(tmp_path / "pi")

    assert type(loaded) is type(policy)
    assert policy_spec(loaded) == policy_spec(policy)
    expected, _ = policy.predict(obs, deterministic=True)
    actual, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actual, expected)
    for (k, a), (k2, b) in zip(
        policy.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert k == k2 and th.equal(a, b)


def test_record_holds_spec_meta_and_checksum(tmp_path):
    policy, _ = bc_policy()
    save_policy(policy, tmp_path / "pi", {"trained_on": "v3"})
    record = read_policy_record(tmp_path / "pi")
    assert record["meta"] == {"trained_on": "v3"}
    assert record["spec"]["net_arch"] == [16, 16] and record["spec"]["activation"] == "Tanh"
    assert record["spec"]["use_sde"] is True and len(record["spec"]["obs_norm"]["mean"]) == 4
    assert record["spec"]["observation_space"]["low"] == ["-inf"] * 4  # strict JSON
    data = (tmp_path / "pi" / WEIGHTS_FILE).read_bytes()
    assert record["weights"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert sorted(p.name for p in (tmp_path / "pi").iterdir()) == [META_FILE, WEIGHTS_FILE]


def test_a_ppo_policy_round_trips(tmp_path):
    env = gym.make("Pendulum-v1")
    th.manual_seed(0)
    init = build_policy(
        new_spec(env.observation_space, env.action_space, net_arch=[8], use_sde=True)
    )
    model = make_kl_ppo(env, init, KLPPOConfig(value_warmup_steps=0, total_timesteps=256))
    model.learn(256)
    save_policy(model.policy, tmp_path / "ppo")
    obs = np.stack([env.observation_space.sample() for _ in range(50)])
    expected, _ = model.policy.predict(obs, deterministic=True)
    actual, _ = load_policy(tmp_path / "ppo").predict(obs, deterministic=True)
    np.testing.assert_array_equal(actual, expected)


def corrupt_truncate(folder):
    path = folder / WEIGHTS_FILE
    path.write_bytes(path.read_bytes()[:-100])


def corrupt_flip_byte(folder):
    path = folder / WEIGHTS_FILE
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def corrupt_delete_weights(folder):
    (folder / WEIGHTS_FILE).unlink()


def corrupt_record(folder):
    (folder / META_FILE).write_text("{not json")


def corrupt_delete_record(folder):
    (folder / META_FILE).unlink()


def _replace_weights(folder, data: bytes):
    """Swap in other bytes and fix the checksum, so that only the content is wrong."""
    (folder / WEIGHTS_FILE).write_bytes(data)
    record = json.loads((folder / META_FILE).read_text())
    record["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    (folder / META_FILE).write_text(json.dumps(record))


def corrupt_wrong_tensors(folder):
    buffer = io.BytesIO()
    th.save({"action_net.weight": th.zeros(3, 3)}, buffer)
    _replace_weights(folder, buffer.getvalue())


def corrupt_pickled_code(folder):
    code = pickle.dumps({"x": hashlib.sha256}, protocol=2)  # a pickled object, not tensors
    _replace_weights(folder, code)


@pytest.mark.parametrize(
    "corrupt",
    [
        corrupt_truncate,
        corrupt_flip_byte,
        corrupt_delete_weights,
        corrupt_record,
        corrupt_delete_record,
        corrupt_wrong_tensors,
        corrupt_pickled_code,
    ],
)
def test_damaged_artifact_raises_integrity_error(tmp_path, corrupt):
    policy, _ = bc_policy()
    folder = save_policy(policy, tmp_path / "pi")
    corrupt(folder)
    with pytest.raises(IntegrityError) as err:
        load_policy(folder)
    assert "\n" not in str(err.value)


def test_meta_must_be_plain_json(tmp_path):
    policy, _ = bc_policy()
    with pytest.raises(InvalidData, match="JSON"):
        save_policy(policy, tmp_path / "pi", {"when": object()})
    assert not (tmp_path / "pi").exists()


# -- files that are not what a policy folder holds: refused before a byte is read -------------


def _saved(tmp_path):
    policy, _ = bc_policy()
    return save_policy(policy, tmp_path / "artifact")


_LOAD = ("import sys; from irpo_data.base.errors import IrpoError\n"
         "from irpo_train.policy.policy_io import load_policy\n"
         "try:\n    load_policy(sys.argv[1])\nexcept IrpoError as e:\n    print(e)\n")


def _load_apart(folder) -> str:
    """``load_policy(folder)``'s one line, from a process of its own that may not hang."""
    import os
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _LOAD, str(folder)], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.parametrize("name", [WEIGHTS_FILE, META_FILE])
def test_a_fifo_in_a_policy_folder_is_refused_without_blocking(tmp_path, name):
    import os

    folder = _saved(tmp_path)
    (folder / name).unlink()
    os.mkfifo(folder / name)
    line = _load_apart(folder)
    assert "is a FIFO, not a regular file; refused" in line, line


def test_sparse_weights_larger_than_recorded_are_refused_before_reading(tmp_path):
    import os
    import time

    folder = _saved(tmp_path)
    os.truncate(folder / WEIGHTS_FILE, 4 << 30)  # 4 GiB that take no disk
    started = time.monotonic()
    with pytest.raises(IntegrityError, match="holds 4,294,967,296 bytes, more than the"):
        load_policy(folder)
    assert time.monotonic() - started < 2


def _stored(store, tmp_path):
    """A saved policy committed to ``store`` (its card pins its files)."""
    import shutil

    folder = _saved(tmp_path)
    staged = store.policies.staging()
    for name in (WEIGHTS_FILE, META_FILE):
        shutil.copy(folder / name, staged / name)
    return store.policies.commit(staged, {"algo": "bc", "task": "reach"}, "pol")


def test_sparse_weights_of_a_stored_policy_are_refused_before_hashing(store, tmp_path):
    import os
    import time

    from irpo_data.core.policies import check_policy_files

    record = _stored(store, tmp_path)
    os.truncate(record.folder / WEIGHTS_FILE, 4 << 30)
    started = time.monotonic()
    with pytest.raises(IntegrityError, match="weights.pt holds [0-9,]+ bytes more than its "
                                             "policy.json records"):
        check_policy_files(record.folder)
    assert time.monotonic() - started < 2


def test_a_net_arch_past_the_cap_is_refused_before_anything_is_built():
    import time

    from irpo_train.base.checks import MAX_PARAMETERS

    started = time.monotonic()
    with pytest.raises(InvalidData, match=f"450,120,002 weights, more than the "
                                          f"{MAX_PARAMETERS:,}"):
        BCConfig(net_arch=[15000, 15000])
    spec = new_spec(OBS, ACT, net_arch=[15000, 15000], use_sde=True)
    with pytest.raises(InvalidData, match="more than the"):
        build_policy(spec)  # a policy.json naming such nets: refused, not built for minutes
    assert time.monotonic() - started < 2
    assert BCConfig(net_arch=[256, 256]).net_arch == [256, 256]


def test_a_fifo_card_is_refused_without_blocking(store, tmp_path):
    import os
    import shutil
    import threading

    from irpo_data.core.policies import check_policy_files

    record = _stored(store, tmp_path)
    copied = tmp_path / "copied"
    shutil.copytree(record.folder, copied)
    (copied / "card.json").unlink()
    os.mkfifo(copied / "card.json")
    heard: list[str] = []

    def check() -> None:
        try:
            check_policy_files(copied)
        except IntegrityError as e:
            heard.append(str(e))

    worker = threading.Thread(target=check, daemon=True)  # a blocked open stays in its thread
    worker.start()
    worker.join(10)
    assert heard and "card.json" in heard[0] and "is a FIFO" in heard[0], heard
