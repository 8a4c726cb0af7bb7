"""Minari import and export: both backends, flat and dict observations, bit-exact round trips."""

from __future__ import annotations

import tempfile
from pathlib import Path

import minari
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import irpo_data
from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.interop.minari import export_minari, import_minari
from tests.factories import reach_cell_goal, reach_version
from tests.irpo_data.interop.interop_factories import make_minari_dataset

FIELDS = ("actions", "rewards", "terminations", "truncations")


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_same_episodes(written: list[dict], loaded) -> None:
    """Episodes as written (dicts of arrays) against a MinariDataset, bit for bit."""
    loaded = list(loaded.iterate_episodes())
    assert len(loaded) == len(written)
    for i, (w, ep) in enumerate(zip(written, loaded, strict=True)):
        obs = w["observations"]
        if isinstance(obs, dict):
            assert set(ep.observations) == set(obs), i
            for k in obs:
                assert same_bits(obs[k], ep.observations[k]), (i, k)
        else:
            assert same_bits(obs, ep.observations), i
        for f in FIELDS:
            assert same_bits(w[f], getattr(ep, f)), (i, f)


@pytest.mark.parametrize("backend", ["hdf5", "arrow", "parquet"])
@pytest.mark.parametrize("dict_obs", [False, True])
def test_import_keeps_every_observation(store, minari_root, backend, dict_obs):
    made = make_minari_dataset(minari_root.parent, 4, dict_obs, backend, seed=1)
    v = import_minari(store, made.dataset_id)
    assert len(v) == 4
    eps = v.episodes()
    assert eps.column("length").to_pylist() == [len(e["actions"]) for e in made.episodes]
    assert eps.column("success").to_pylist() == [False, True, False, True]
    steps = v.to_numpy(["obs", "action", "reward"])
    key = "obs.observation" if dict_obs else "obs"
    first = (lambda e: e["observations"]["observation"]) if dict_obs else (
        lambda e: e["observations"])
    assert same_bits(steps[key], np.concatenate([first(e)[:-1] for e in made.episodes]))
    assert same_bits(steps["action"], np.concatenate([e["actions"] for e in made.episodes]))
    assert same_bits(steps["reward"], np.concatenate([e["rewards"] for e in made.episodes]))
    final = eps.column("final_obs").combine_chunks()
    final = final.field("observation") if dict_obs else final
    assert same_bits(np.stack(final.to_numpy(zero_copy_only=False)).astype(np.float32),
                     np.stack([first(e)[-1] for e in made.episodes]))
    params = v.manifest["op"]["params"]
    assert params["format"] == "minari" and params["backend"] == backend
    assert params["dataset"] == made.dataset_id and len(params["checksum"]) == 64
    assert v.task is None


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_without_is_success_the_store_uses_terminated(store, minari_root, backend):
    made = make_minari_dataset(minari_root.parent, 4, True, backend, seed=2, success=False)
    v = import_minari(store, made.dataset_id)
    assert v.episodes().column("success").to_pylist() == [
        bool(e["terminations"][-1]) for e in made.episodes]


@pytest.mark.parametrize("which", ["folder", "data"])
def test_import_by_path(store, minari_root, which):
    made = make_minari_dataset(minari_root.parent, 2, False, "hdf5")
    by_id = import_minari(store, made.dataset_id)
    path = made.path if which == "folder" else made.path / "data"
    by_path = store.import_minari(str(path))
    assert (by_path.episodes().column("episode_uid").to_pylist()
            == by_id.episodes().column("episode_uid").to_pylist())
    assert by_path.manifest["op"]["params"]["dataset"] == str(made.path.resolve() if which ==
                                                               "folder" else path.resolve())


def test_task_is_inferred_from_the_env_id(store, minari_root):
    made = make_minari_dataset(minari_root.parent, 2, False, "hdf5", env_id="HalfCheetah-v5")
    v = import_minari(store, made.dataset_id)
    assert v.task == "halfcheetah"
    assert v.manifest["op"]["params"]["task_inferred"] is True
    out = export_minari(v, "irpo/cheetah-v0", backend="hdf5")
    assert minari.load_dataset("irpo/cheetah-v0").env_spec.id == "HalfCheetah-v5"
    assert Path(out) == minari_root / "irpo/cheetah-v0"


def test_a_reach_version_exports_with_its_goals(store, minari_root):
    v = reach_version(store, [(0, 3), (100, 5), (4095, 2)])
    export_minari(v, "irpo/reach-v0", backend="arrow")
    ds = minari.load_dataset("irpo/reach-v0")
    assert ds.env_spec.id == "irpo/Reach-v0"
    goals = [ep.observations["desired_goal"][0] for ep in ds.iterate_episodes()]
    np.testing.assert_allclose(goals, [reach_cell_goal(k) for k in (0, 100, 4095)], atol=1e-6)
    back = import_minari(store, "irpo/reach-v0", task="reach")
    assert back.episodes().column("goal_key").to_pylist() == [0, 100, 4095]


def test_not_a_minari_dataset(store, minari_root, tmp_path):
    (tmp_path / "junk").mkdir()
    for what in (tmp_path / "junk", "nobody/nothing-v0"):
        with pytest.raises(InvalidData, match=r"is not a Minari dataset \(no data/metadata.json"):
            import_minari(store, str(what))
    assert store.refs() == {}


def test_nan_is_refused_naming_episode_and_step_unless_allowed(store, minari_root):
    made = make_minari_dataset(minari_root.parent, 3, False, "hdf5", lengths=[4, 5, 6])
    import h5py

    with h5py.File(made.path / "data" / "main_data.hdf5", "a") as f:
        f["episode_1/observations"][2, 0] = np.nan
    with pytest.raises(InvalidData, match="episode 1 step 2"):
        import_minari(store, made.dataset_id)
    v = import_minari(store, made.dataset_id, allow_nan=True)
    assert np.isnan(v.to_numpy(["obs"])["obs"][4 + 2, 0])
    export_minari(v, "test/nan-v0", backend="hdf5")
    ep = minari.load_dataset("test/nan-v0")[1]
    assert np.isnan(ep.observations[2, 0])


def test_export_refuses_an_existing_id_unless_overwrite(store, minari_root):
    made = make_minari_dataset(minari_root.parent, 2, False, "hdf5", seed=3)
    v = import_minari(store, made.dataset_id)
    with pytest.raises(NameExists, match="already exists"):
        export_minari(v, made.dataset_id)
    export_minari(v, made.dataset_id, backend="arrow", overwrite=True)
    assert minari.load_dataset(made.dataset_id).storage.metadata["data_format"] == "arrow"
    assert_same_episodes(made.episodes, minari.load_dataset(made.dataset_id))
    assert not [p for p in made.path.parent.iterdir() if p.name.startswith(".tmp")]


def test_export_checks_backend_and_id(store, minari_root):
    made = make_minari_dataset(minari_root.parent, 1, False, "hdf5")
    v = import_minari(store, made.dataset_id)
    with pytest.raises(InvalidData, match="backend"):
        export_minari(v, "test/x-v0", backend="zip")
    with pytest.raises(InvalidData, match="dataset id"):
        export_minari(v, "no version here!")


def test_export_under_an_explicit_root(store, minari_root, tmp_path):
    v = reach_version(store, [(5, 4)])
    out = export_minari(v, "ns/deep/reach-v1", backend="hdf5", path=tmp_path / "elsewhere")
    assert Path(out) == tmp_path / "elsewhere" / "ns/deep/reach-v1"
    assert (tmp_path / "elsewhere" / "ns" / "deep" / "namespace_metadata.json").is_file()
    assert import_minari(store, out, task="reach").episodes().column("episode_uid").to_pylist() \
        == v.episodes().column("episode_uid").to_pylist()


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    lengths=st.lists(st.integers(1, 9), min_size=1, max_size=4),
    dict_obs=st.booleans(),
    source=st.sampled_from(["hdf5", "arrow"]),
    target=st.sampled_from(["hdf5", "arrow"]),
    obs_dtype=st.sampled_from(["float32", "float64"]),
    reward_dtype=st.sampled_from(["float32", "float64"]),
    seed=st.integers(0, 2**16),
)
def test_round_trip_is_bit_exact(lengths, dict_obs, source, target, obs_dtype, reward_dtype,
                                 seed):
    """import -> export -> minari.load_dataset gives back every array bit for bit."""
    with tempfile.TemporaryDirectory() as tmp, pytest.MonkeyPatch.context() as mp:
        tmp = Path(tmp)
        mp.setenv("MINARI_DATASETS_PATH", str(tmp / "minari"))
        made = make_minari_dataset(tmp, len(lengths), dict_obs, source, seed, lengths=lengths,
                                   obs_dtype=obs_dtype, reward_dtype=reward_dtype)
        store = irpo_data.init_store(tmp / "store")
        v = import_minari(store, made.dataset_id)
        export_minari(v, "out/copy-v0", backend=target)
        assert_same_episodes(made.episodes, minari.load_dataset("out/copy-v0"))


@pytest.mark.parametrize("shades", ["one", "many"])
def test_jpeg_frames_of_one_size_or_many_go_back_as_minari_laid_them_out(store, minari_root,
                                                                         shades):
    """Frames whose JPEG files have one size are a (T, L) uint8 dataset in Minari's hdf5,
    others a variable-length one; the export lays them out the same, with the same bytes."""
    import warnings

    import gymnasium as gym
    import h5py
    from minari.data_collector.episode_buffer import EpisodeBuffer

    space = gym.spaces.Box(0, 255, (32, 32, 3), np.uint8)
    rng = np.random.default_rng(0)
    frames = (np.full((4, 32, 32, 3), 90, np.uint8) if shades == "one"
              else rng.integers(0, 256, (4, 32, 32, 3), dtype=np.uint8))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            "frames/cam-v0", [EpisodeBuffer(observations=frames, actions=np.zeros(3, np.int64),
                                            rewards=np.ones(3), terminations=np.zeros(3, bool),
                                            truncations=np.arange(3) == 2)],
            observation_space=space, action_space=gym.spaces.Discrete(2), data_format="hdf5")
    v = import_minari(store, "frames/cam-v0")
    assert v.spec["obs"] == {"shape": [], "dtype": "binary"}
    export_minari(v, "frames/back-v0", backend="hdf5")

    def stored(dataset_id):
        with h5py.File(minari_root / dataset_id / "data" / "main_data.hdf5") as f:
            obs = f["episode_0/observations"]
            return obs.shape, [np.asarray(row).tobytes() for row in obs[()]]

    assert stored("frames/back-v0") == stored("frames/cam-v0")
    assert len(stored("frames/cam-v0")[0]) == (2 if shades == "one" else 1)
    original, back = (next(minari.load_dataset(d).iterate_episodes())
                      for d in ("frames/cam-v0", "frames/back-v0"))
    assert same_bits(original.observations, back.observations)
