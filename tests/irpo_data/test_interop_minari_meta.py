"""A Minari round trip keeps everything around the arrays: metadata, env specs, spaces."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from irpo_data.interop.minari import export_minari, import_minari
from tests.factories import reach_version
from tests.irpo_data.interop_factories import make_minari_dataset

IGNORED = ("dataset_id", "dataset_size")


@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path


def _source(minari_home, backend):
    import gymnasium as gym

    made = make_minari_dataset(minari_home, 4, backend=backend, obs_dim=3, action_dim=1,
                               env_id="Pendulum-v1")
    path = made.path / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    meta |= {"eval_env_spec": gym.spec("Pendulum-v1").to_json(), "requirements": ["gymnasium"],
             "ref_min_score": -1500.0, "ref_max_score": -100.0,
             "num_episodes_average_score": 10}
    path.write_text(json.dumps(meta))
    return made


def _load(dataset_id):
    import minari

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.load_dataset(dataset_id)


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_import_then_export_gives_back_the_metadata(store, minari_home, backend):
    made = _source(minari_home, backend)
    v = import_minari(store, made.dataset_id)
    export_minari(v, "back/pendulum-v0", backend=backend)
    original, back = _load(made.dataset_id), _load("back/pendulum-v0")
    a = {k: v for k, v in original.storage.metadata.items() if k not in IGNORED}
    b = {k: v for k, v in back.storage.metadata.items() if k not in IGNORED}
    assert a == b
    assert original.observation_space == back.observation_space
    assert original.action_space == back.action_space
    assert back.recover_environment().spec.id == "Pendulum-v1"
    assert back.recover_environment(eval_env=True).spec.id == "Pendulum-v1"
    import minari

    score = minari.get_normalized_score(back, np.array([-800.0]))
    assert score == minari.get_normalized_score(original, np.array([-800.0]))
    for ep_a, ep_b in zip(original.iterate_episodes(), back.iterate_episodes(), strict=True):
        assert ep_a.observations.dtype == ep_b.observations.dtype
        np.testing.assert_array_equal(ep_a.observations, ep_b.observations)


def test_an_export_combines_with_its_original(store, minari_home):
    import minari

    made = _source(minari_home, "hdf5")
    export_minari(import_minari(store, made.dataset_id), "back/pendulum-v0", backend="hdf5")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        combined = minari.combine_datasets([_load(made.dataset_id), _load("back/pendulum-v0")],
                                           "both-v0")
    assert combined.total_episodes == 8


def test_a_derived_version_keeps_its_sources_spec_and_says_how_it_was_made(store,
                                                                           minari_home):
    made = _source(minari_home, "hdf5")
    v1 = import_minari(store, made.dataset_id)
    v2 = import_minari(store, str(made.path), name="again")
    boosted = store.boost(v1, v2, f="return", key="none")
    export_minari(boosted, "derived/pendulum-v0", backend="hdf5")
    meta = _load("derived/pendulum-v0").storage.metadata
    assert meta["algorithm_name"] == "irpo-data boost"
    assert v1.id[:12] in meta["description"] and made.dataset_id in meta["description"]
    assert json.loads(meta["env_spec"])["id"] == "Pendulum-v1"
    assert meta["author"] == {"tests"}


def test_a_task_version_exports_an_env_that_a_fresh_process_recovers(store, minari_home):
    pytest.importorskip("pybullet")
    v = reach_version(store, [(1, 4), (2, 3)])
    export_minari(v, "task/reach-v0", backend="hdf5")
    spec = json.loads(_load("task/reach-v0").storage.metadata["env_spec"])
    assert spec["entry_point"] == "irpo_train.tasks.reach:ReachEnv"
    assert spec["max_episode_steps"] == 50
    script = ("import minari, warnings; warnings.simplefilter('ignore'); "
              "env = minari.load_dataset('task/reach-v0').recover_environment(); "
              "print(env.spec.id, env.action_space.shape)")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "irpo/Reach-v0 (3,)" in out.stdout
