"""Minari datasets whole through import and export, read back by Minari's own ``load_dataset``
equal to their originals: an env whose infos are ``{}``, info keys that differ between episodes
(the store holds nulls where an episode lacks one), and the keys a custom
``EpisodeMetadataCallback`` adds to each episode's metadata."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from irpo_data.interop.minari import export_minari, import_minari
from tests.irpo_data.test_minari_conformance import assert_same, assert_same_episodes, load

LENGTHS = (3, 5, 4)


def make(dataset_id: str, infos, fmt: str = "hdf5", metadata=None) -> str:
    """A dataset of ``LENGTHS`` episodes written by ``minari.create_dataset_from_buffers``;
    ``infos(i, t)`` gives episode i's infos (T + 1 rows, as Minari's DataCollector hands them
    over), ``metadata`` each episode's extra metadata (as a custom callback adds it)."""
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rng = np.random.default_rng(3)
    buffers = [EpisodeBuffer(observations=rng.normal(size=(t + 1, 2)).astype(np.float32),
                             actions=rng.uniform(-1, 1, (t, 1)).astype(np.float32),
                             rewards=rng.normal(size=t), terminations=np.zeros(t, bool),
                             truncations=np.arange(t) == t - 1, infos=infos(i, t))
               for i, t in enumerate(LENGTHS)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=gym.spaces.Box(-9, 9, (2,), np.float32),
            action_space=gym.spaces.Box(-1, 1, (1,), np.float32), algorithm_name="test",
            author="tests", author_email="tests@example.org", code_permalink="https://example.org",
            description="whole", data_format=fmt)
        if metadata is not None:
            ds.storage.update_episode_metadata(metadata, range(len(LENGTHS)))
    return dataset_id


def round_trip(store, dataset_id: str, fmt: str = "hdf5"):
    version = import_minari(store, dataset_id)
    back_id = dataset_id.replace("test/", "back/")
    export_minari(version, back_id, backend=fmt)
    return version, load(dataset_id), load(back_id)


def test_an_env_whose_infos_are_empty_exports_empty_infos_not_none(store, minari_home):
    _, original, back = round_trip(store, make("test/empty-infos-v0", lambda i, t: {}))
    assert [ep.infos for ep in original.iterate_episodes()] == [{}, {}, {}]
    assert_same_episodes(original, back)
    _, original, back = round_trip(store, make("test/no-infos-v0", lambda i, t: None))
    assert [ep.infos for ep in back.iterate_episodes()] == [None, None, None]  # as it was
    assert_same_episodes(original, back)


def differing(i: int, t: int) -> dict:
    """Episode 0: ``a`` (ints) and ``pos`` (2 floats per step); 1: ``b`` (flags) only; 2: all."""
    steps = np.arange(t + 1)
    a, b = {"a": steps * 10}, {"b": steps % 2 == 0}
    pos = {"pos": np.stack([steps, -steps], 1).astype(np.float32)}
    return [a | pos, b, a | b | pos][i]


def test_info_keys_that_differ_between_episodes_import_as_nulls_and_export_as_written(
        store, minari_home):
    version, original, back = round_trip(store, make("test/differing-infos-v0", differing))
    assert_same_episodes(original, back)  # each episode with its own keys, values and dtypes
    assert set(version.spec["extra"]) == {"infos_a", "infos_b", "infos_pos"}
    nulls = store.sql(f"SELECT count(*) FILTER (WHERE infos_a IS NULL) AS a, "
                      f"count(*) FILTER (WHERE infos_b IS NULL) AS b, "
                      f"count(*) FILTER (WHERE infos_pos IS NULL) AS pos "
                      f'FROM "{version.name}".steps').to_pylist()
    assert nulls == [{"a": LENGTHS[1], "b": LENGTHS[0], "pos": LENGTHS[1]}]
    arrays = version.to_numpy(["infos_a", "infos_pos"])  # numpy has no null: zeros there
    assert arrays["infos_a"].dtype == np.int64 and arrays["infos_pos"].shape == (12, 2)
    assert not arrays["infos_a"][LENGTHS[0]:LENGTHS[0] + LENGTHS[1]].any()
    absent = [(m or {}).get("infos_absent") for m in version.episode_meta()]
    assert absent == [["b"], ["a", "pos"], None]


@pytest.mark.parametrize("fmt", ["hdf5", "arrow"])
def test_the_keys_a_custom_episode_metadata_callback_adds_are_kept_and_exported(
        store, minari_home, fmt):
    # hdf5 keeps numpy values as attributes (their dtype too); arrow keeps JSON
    added = [{"difficulty": np.float32(0.25 * i), "level": i, "tag": f"run {i}",
              "weights": np.arange(3, dtype=np.int32) * i} if fmt == "hdf5" else
             {"difficulty": 0.25 * i, "level": i, "tag": f"run {i}", "weights": [0, i, 2 * i],
              "nested": {"seen": i % 2 == 0}} for i in range(len(LENGTHS))]
    dataset_id = make(f"test/custom-meta-{fmt}-v0", lambda i, t: None, fmt, metadata=added)
    version, original, back = round_trip(store, dataset_id, fmt)
    ids = range(len(LENGTHS))
    for a, b in zip(original.storage.get_episode_metadata(ids),
                    back.storage.get_episode_metadata(ids), strict=True):
        custom = [k for k in a if k not in ("id", "total_steps")]
        assert len(custom) >= 4
        assert_same({k: a[k] for k in custom}, {k: b[k] for k in custom}, "metadata")
    assert_same_episodes(original, back)
    # a dataset whose episodes carry no such keys keeps no metadata for them (its id as before)
    plain = import_minari(store, make(f"test/plain-{fmt}-v0", lambda i, t: None, fmt))
    assert "episode_meta" not in plain.episodes().column_names
