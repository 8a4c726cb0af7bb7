"""D4RL HDF5 import: episode boundaries, final observations, goals, infos, refusals."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from irpo_data.base.errors import InvalidData
from irpo_data.interop.d4rl import import_d4rl
from tests.irpo_data.interop.interop_factories import make_d4rl_file


def load(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in ("observations", "actions", "rewards", "terminals",
                                      "timeouts", "next_observations") if k in f}


def final_obs(v) -> np.ndarray:
    return np.stack(v.episodes().column("final_obs").to_numpy(zero_copy_only=False))


@pytest.mark.parametrize("ends", ["timeout", "terminal", "mixed"])
def test_episodes_end_at_terminals_and_timeouts(store, tmp_path, ends):
    path = make_d4rl_file(tmp_path, (5, 7, 4), ends=ends)
    raw = load(path)
    v = import_d4rl(store, path)
    eps = v.episodes()
    assert eps.column("length").to_pylist() == [5, 7, 4]
    steps = v.to_numpy(["obs", "action", "reward", "terminated", "truncated"])
    assert steps["obs"].tobytes() == raw["observations"].tobytes()
    assert steps["action"].tobytes() == raw["actions"].tobytes()
    assert steps["reward"].dtype == np.float32
    assert (steps["terminated"] == raw["terminals"]).all()
    assert (steps["truncated"] == raw["timeouts"]).all()
    assert final_obs(v).tobytes() == raw["next_observations"][[4, 11, 15]].tobytes()
    params = v.manifest["op"]["params"]
    assert params["final_obs"] == "next_observations"
    assert params["unfinished_last_episode"] is None
    assert len(params["checksum"]) == 64 and params["steps"] == 16


def test_an_unfinished_last_trajectory_is_kept_as_truncated(store, tmp_path):
    path = make_d4rl_file(tmp_path, (5, 7), unfinished=3)
    v = store.import_d4rl(path)
    eps = v.episodes()
    assert eps.column("length").to_pylist() == [5, 7, 3]
    trunc = v.to_numpy(["truncated"])["truncated"]
    assert trunc[-1] and trunc.sum() == 3
    assert v.manifest["op"]["params"]["unfinished_last_episode"] == "kept as truncated"


def test_without_next_observations_the_last_one_is_repeated_and_said(store, tmp_path):
    path = make_d4rl_file(tmp_path, (3, 4), next_observations=False)
    raw = load(path)
    v = import_d4rl(store, path)
    assert final_obs(v).tobytes() == raw["observations"][[2, 6]].tobytes()
    assert v.manifest["op"]["params"]["final_obs"].startswith("unavailable")


def test_old_files_without_timeouts_end_only_at_terminals(store, tmp_path):
    path = make_d4rl_file(tmp_path, (3, 4), ends="terminal", timeouts=False, unfinished=2)
    v = import_d4rl(store, path)
    assert v.episodes().column("length").to_pylist() == [3, 4, 2]
    assert v.manifest["op"]["params"]["timeouts"] is False


def test_infos_goal_is_the_episode_goal_and_other_infos_are_columns(store, tmp_path):
    path = make_d4rl_file(tmp_path, (3, 4, 2), goal_dim=2)
    with h5py.File(path, "r") as f:
        goals, qpos = f["infos/goal"][()], f["infos/qpos"][()]
    v = import_d4rl(store, path)
    np.testing.assert_array_equal(v.episodes().column("goal").to_pylist(), goals[[0, 3, 7]])
    assert "infos_goal" not in v.columns()
    assert v.to_numpy(["infos_qpos"])["infos_qpos"].tobytes() == qpos.tobytes()
    params = v.manifest["op"]["params"]
    assert params["extra_columns"] == {"infos_qpos": "infos/qpos"}
    assert "metadata/policy/fc0/weight" in params["skipped"]


def test_a_goal_that_moves_within_an_episode_is_also_kept_per_step(store, tmp_path):
    goal = np.arange(9 * 2, dtype=np.float64).reshape(9, 2)
    path = make_d4rl_file(tmp_path, (4, 5), overrides={"infos/goal": goal})
    v = import_d4rl(store, path)
    np.testing.assert_array_equal(v.episodes().column("goal").to_pylist(), goal[[0, 4]])
    assert (v.to_numpy(["infos_goal"])["infos_goal"] == goal).all()
    assert v.manifest["op"]["params"]["goal_varies_within_episodes"].startswith("2 episodes")


def test_arrays_of_different_lengths_are_named(store, tmp_path):
    path = make_d4rl_file(tmp_path, (3, 4), overrides={"rewards": np.zeros(6, np.float32)})
    with pytest.raises(InvalidData, match=r"different lengths.*rewards 6"):
        import_d4rl(store, path)
    assert store.refs() == {}


def test_not_hdf5_or_not_d4rl(store, tmp_path):
    junk = tmp_path / "junk.hdf5"
    junk.write_text("not hdf5")
    with pytest.raises(InvalidData, match="is not an HDF5 file"):
        import_d4rl(store, junk)
    with pytest.raises(InvalidData, match="does not exist"):
        import_d4rl(store, tmp_path / "missing.hdf5")
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f["observations"] = np.zeros((3, 2))
    with pytest.raises(InvalidData, match="no actions, rewards, terminals"):
        import_d4rl(store, other)


def test_nan_is_refused_with_episode_and_step_unless_allowed(store, tmp_path):
    obs = np.random.default_rng(0).normal(size=(9, 4)).astype(np.float32)
    obs[6, 1] = np.nan
    path = make_d4rl_file(tmp_path, (4, 5), overrides={"observations": obs})
    with pytest.raises(InvalidData, match="episode 1 step 2"):
        import_d4rl(store, path)
    v = import_d4rl(store, path, allow_nan=True)
    assert np.isnan(v.to_numpy(["obs"])["obs"][6, 1])


def test_a_large_file_imports_quickly(store, tmp_path):
    """200k steps in 200 episodes: slicing, no per-step Python (generous bound for CI)."""
    import time

    path = make_d4rl_file(tmp_path, [1000] * 200, obs_dim=17, action_dim=6, infos=False)
    t0 = time.perf_counter()
    v = import_d4rl(store, path, task="halfcheetah")
    assert time.perf_counter() - t0 < 10
    assert v.manifest["steps"] == 200_000 and v.task == "halfcheetah"
