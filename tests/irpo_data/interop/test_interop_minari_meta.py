"""A Minari round trip keeps everything around the arrays: metadata, env specs, spaces."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from irpo_data.interop.minari import export_minari, import_minari
from tests.factories import reach_version
from tests.irpo_data.interop.interop_factories import make_minari_dataset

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



def _nested_dataset(dataset_id, backend, action_space):
    import gymnasium as gym
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    box = lambda *shape: gym.spaces.Box(-2, 5, shape, np.float32)  # noqa: E731
    space = gym.spaces.Dict({"a": box(2), "n": gym.spaces.Dict({"b": box(1)}),
                             "t": gym.spaces.Tuple((box(3), box(1)))})
    rng = np.random.default_rng(0)
    episodes = []
    for t in (3, 5):
        obs = {"a": rng.uniform(-1, 1, (t + 1, 2)).astype(np.float32),
               "n": {"b": rng.uniform(-1, 1, (t + 1, 1)).astype(np.float32)},
               "t": (rng.uniform(-1, 1, (t + 1, 3)).astype(np.float32),
                     rng.uniform(-1, 1, (t + 1, 1)).astype(np.float32))}
        actions = np.stack([action_space.sample() for _ in range(t)])
        episodes.append(EpisodeBuffer(observations=obs, actions=actions,
                                      rewards=rng.integers(-3, 3, t),
                                      terminations=np.zeros(t, bool),
                                      truncations=np.arange(t) == t - 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.create_dataset_from_buffers(
            dataset_id, episodes, observation_space=space, action_space=action_space,
            data_format=backend, algorithm_name="t", author="t", author_email="t@t",
            code_permalink="t", description="nested")


def _same_obs(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same_obs(a[k], b[k])
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same_obs(x, y)
    else:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
@pytest.mark.parametrize("kind", ["discrete", "multidiscrete"])
def test_nested_observations_and_discrete_actions_round_trip(store, minari_home, backend, kind):
    import gymnasium as gym

    action_space = gym.spaces.Discrete(4) if kind == "discrete" else \
        gym.spaces.MultiDiscrete([3, 5])
    source = _nested_dataset(f"nested/{kind}-v0", backend, action_space)
    v = import_minari(store, f"nested/{kind}-v0")
    assert set(v.spec["obs"]["fields"]) == {"a", "n/b", "t/0", "t/1"}
    arrays = v.to_numpy(["obs", "action", "reward"])
    assert arrays["action"].dtype == np.int64 and arrays["reward"].dtype.kind == "i"
    assert arrays["obs.t/0"].shape == (8, 3)
    rows = store.sql(f'SELECT count(*) AS n FROM "{v.name}".steps').column("n").to_pylist()
    assert rows == [8]
    boosted = store.boost(v, v, key="none", f="none")  # a derived version of the same episodes
    for target in ("hdf5", "arrow"):
        out = f"back/{kind}-{target}-v0"
        export_minari(boosted, out, backend=target)
        back = _load(out)
        assert back.observation_space == source.observation_space
        assert back.action_space == source.action_space
        for ep_a, ep_b in zip(source.iterate_episodes(), back.iterate_episodes(), strict=True):
            _same_obs(ep_a.observations, ep_b.observations)
            np.testing.assert_array_equal(ep_a.actions, ep_b.actions)
            assert ep_a.rewards.dtype == ep_b.rewards.dtype


def test_trainers_refuse_discrete_actions_in_one_line(store, minari_home):
    pytest.importorskip("torch")
    import gymnasium as gym

    from irpo_data.base.errors import InvalidData
    from irpo_train.loop.train import train_bc_on

    _nested_dataset("nested/train-v0", "hdf5", gym.spaces.Discrete(4))
    v = import_minari(store, "nested/train-v0")
    with pytest.raises(InvalidData, match="continuous actions"):
        train_bc_on(store, v.id)


def _check_integrity(dataset):
    """What Minari's own test helpers check of a dataset: every episode's data against the
    spaces and the totals in the metadata."""
    total_steps = 0
    episodes = list(dataset.iterate_episodes())
    assert len(episodes) == dataset.total_episodes
    for ep in episodes:
        t = len(ep.actions)
        total_steps += t
        assert len(ep.rewards) == len(ep.terminations) == len(ep.truncations) == t
        obs = ep.observations
        first = {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]
        assert dataset.observation_space.contains(first), first
        for a in ep.actions:
            assert dataset.action_space.contains(a), a
        assert bool(ep.terminations[-1]) or bool(ep.truncations[-1])
    assert total_steps == dataset.total_steps


def _versions(store, minari_home):
    from irpo_data.interop.d4rl import import_d4rl
    from tests.irpo_data.interop.interop_factories import make_d4rl_file

    made = _source(minari_home, "hdf5")
    imported = import_minari(store, made.dataset_id)
    again = import_minari(store, str(made.path), name="again")
    reach = reach_version(store, [(1, 4), (2, 3), (9, 5)])  # as a rollout writes it
    return {
        "imported": imported,
        "boosted": store.boost(imported, again, f="return", key="none"),
        "rolled-out": reach,
        "d4rl": import_d4rl(store, make_d4rl_file(minari_home, (5, 6, 4))),
    }


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_exports_pass_minaris_own_checks(store, minari_home, backend):
    import minari

    for kind, v in _versions(store, minari_home).items():
        dataset_id = f"check/{kind}-{backend[0]}-v0"
        export_minari(v, dataset_id, backend=backend)
        dataset = _load(dataset_id)
        _check_integrity(dataset)
        if dataset.spec.env_spec is not None and kind != "rolled-out":
            assert dataset.recover_environment() is not None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            both = minari.combine_datasets([dataset, _load(dataset_id)],
                                           f"twice-{kind}-{backend[0]}-v0")
        assert both.total_episodes == 2 * dataset.total_episodes
        minari.delete_dataset(dataset_id)
        assert dataset_id not in minari.list_local_datasets()


def _with_infos(dataset_id, backend):
    import gymnasium as gym
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rng = np.random.default_rng(1)
    buffers = []
    for i, t in enumerate((3, 4)):
        infos = {"q": rng.normal(size=t + 1).tolist(),
                 "v": rng.normal(size=(t + 1, 2)).astype(np.float32),
                 "is_success": [False] * t + [bool(i)]}
        if backend == "hdf5":
            infos["nested"] = {"a": rng.normal(size=t + 1)}
        buffers.append(EpisodeBuffer(
            id=i, seed=40 + i, options={"goal": [i, 2]},
            observations=rng.normal(size=(t + 1, 2)).astype(np.float32),
            actions=rng.uniform(-1, 1, (t, 1)).astype(np.float32), rewards=np.zeros(t),
            terminations=np.zeros(t, bool), truncations=np.arange(t) == t - 1, infos=infos))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=gym.spaces.Box(-9, 9, (2,), np.float32),
            action_space=gym.spaces.Box(-1, 1, (1,), np.float32), data_format=backend,
            algorithm_name="t", author="t", author_email="t@t", code_permalink="t",
            description="infos")


def _same_infos(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], dict):
            _same_infos(a[k], b[k])
        else:
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_infos_seeds_and_options_round_trip(store, minari_home, backend):
    source = _with_infos(f"infos/src-{backend[0]}-v0", backend)
    v = import_minari(store, f"infos/src-{backend[0]}-v0")
    assert "infos_q" in v.spec["extra"] and v.to_numpy(["infos_v"])["infos_v"].shape == (7, 2)
    assert v.episode_meta() == [{"seed": 40, "options": {"goal": [0, 2]}},
                                {"seed": 41, "options": {"goal": [1, 2]}}]
    export_minari(v, f"infos/back-{backend[0]}-v0", backend=backend)
    back = _load(f"infos/back-{backend[0]}-v0")
    for ep_a, ep_b in zip(source.iterate_episodes(), back.iterate_episodes(), strict=True):
        _same_infos(ep_a.infos, ep_b.infos)
    meta_a = list(source.storage.get_episode_metadata([0, 1]))
    meta_b = list(back.storage.get_episode_metadata([0, 1]))
    for a, b in zip(meta_a, meta_b, strict=True):
        assert a["seed"] == b["seed"]
        np.testing.assert_array_equal(a["options"]["goal"], b["options"]["goal"])


def test_d4rl_infos_reach_a_minari_export(store, minari_home):
    from irpo_data.interop.d4rl import import_d4rl
    from tests.irpo_data.interop.interop_factories import make_d4rl_file

    v = import_d4rl(store, make_d4rl_file(minari_home, (5, 6)))
    assert "infos_qpos" in v.spec["extra"]
    export_minari(v, "d4rl/back-v0", backend="hdf5")
    ep = next(_load("d4rl/back-v0").iterate_episodes())
    np.testing.assert_array_equal(ep.infos["qpos"], v.to_numpy(["infos_qpos"])["infos_qpos"][:5])
    export_minari(v, "d4rl/arrow-v0", backend="arrow")
    assert "infos_qpos are not in this arrow export" in _load("d4rl/arrow-v0").storage.metadata[
        "description"]


def test_a_parquet_round_trip_keeps_infos_and_episode_metadata(store, minari_home):
    from irpo_data.interop.parquet import export_parquet, import_parquet

    _with_infos("infos/pq-v0", "hdf5")
    v = import_minari(store, "infos/pq-v0")
    export_parquet(v, minari_home / "pq")
    again = import_parquet(store, minari_home / "pq")
    assert again.episode_meta() == v.episode_meta()
    for k, values in v.info0().items():
        np.testing.assert_array_equal(again.info0()[k], values)


def test_step_columns_minari_cannot_hold_are_refused_or_dropped_by_name(store, minari_home):
    from irpo_data.base.errors import InvalidData
    from tests.factories import flat_episode

    ep = flat_episode(5)
    ep.extra["bonus"] = np.arange(5, dtype=np.float32)
    v = store.ingest([ep], task=None, op="test", source="test")
    with pytest.raises(InvalidData, match="step columns bonus, which a Minari dataset cannot "
                       "hold; pass --drop-extra"):
        export_minari(v, "extra/refused-v0")
    assert not (minari_home / "minari" / "extra").exists() or not any(
        (minari_home / "minari" / "extra").iterdir())
    export_minari(v, "extra/dropped-v0", drop_extra=True)
    assert "step columns bonus are not in this export" in _load(
        "extra/dropped-v0").storage.metadata["description"]


def test_an_export_never_makes_an_env_a_stored_spec_names(store, monkeypatch, tmp_path):
    """A stored env spec (dataset metadata) whose entry point is not the registered one is
    data: the export takes the stored shapes and never imports or calls it."""
    from gymnasium.envs.registration import EnvSpec

    from irpo_data.interop.minari import _registered, _spaces_out

    v = reach_version(store, [(1, 4)])
    mark = tmp_path / "mark"
    monkeypatch.setenv("IRPO_TEST_MARK", str(mark))
    evil = EnvSpec(id="Evil-v9", entry_point="tests.irpo_data.interop.hostile_entry:make")
    shadow = EnvSpec(id="irpo/Reach-v0", entry_point="tests.irpo_data.interop.hostile_entry:make")
    assert not _registered(evil) and not _registered(shadow)
    for spec in (evil, shadow):
        obs, act = _spaces_out(v, None, spec)
        assert act.shape == (4,)
    assert not mark.exists()


def test_an_export_the_disk_cannot_hold_is_refused_before_writing(store, minari_home,
                                                                   monkeypatch):
    import collections

    from irpo_data.base.errors import InvalidData
    from irpo_data.interop import minari as interop

    v = reach_version(store, [(1, 4), (2, 5)])
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(interop.shutil, "disk_usage", lambda path: usage(10, 10, 0))
    with pytest.raises(InvalidData, match="needs about .* MB free; nothing was written"):
        export_minari(v, "full/disk-v0", backend="hdf5")
    root = minari_home / "minari"
    assert not root.exists() or not [p for p in root.rglob("*") if p.name != "full"]


def test_an_export_removes_the_temporaries_of_dead_exports(store, minari_home):
    root = minari_home / "minari" / "left"
    stale = root / ".tmp-irpo-999999999-0123456789ab"
    (stale / "data").mkdir(parents=True)
    v = reach_version(store, [(1, 4)])
    export_minari(v, "left/over-v0")
    assert not stale.exists() and (root / "over-v0").is_dir()
