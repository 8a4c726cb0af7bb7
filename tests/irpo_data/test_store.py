"""The store: ids, names, validation at ingest, the loader, verify and gc."""

from __future__ import annotations

import json

import numpy as np
import pytest

import irpo_data
from irpo_data.base.errors import (
    AmbiguousVersion,
    InvalidData,
    NameExists,
    StoreNotFound,
    VersionNotFound,
)
from tests.factories import flat_episode, goal_episode, reach_cell_goal, reach_version


def test_open_store_resolves_argument_then_env_then_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert irpo_data.init_store().root.name == "irpo-store"
    monkeypatch.setenv("IRPO_STORE", str(tmp_path / "other"))
    assert irpo_data.init_store().root == tmp_path / "other"
    assert irpo_data.open_store(tmp_path / "irpo-store").root == tmp_path / "irpo-store"


def test_a_folder_that_is_not_a_store(tmp_path):
    (tmp_path / "junk").mkdir()
    with pytest.raises(StoreNotFound, match="not an irpo-data store"):
        irpo_data.open_store(tmp_path / "junk")
    (tmp_path / "junk" / "file").write_text("x")
    with pytest.raises(StoreNotFound, match="is not an irpo-data store"):
        irpo_data.init_store(tmp_path / "junk")


def test_versions_are_named_in_order_and_resolve_by_name_id_prefix(store):
    v1 = reach_version(store, [(1, 4)])
    v2 = reach_version(store, [(2, 5)], seed=1)
    assert (v1.name, v2.name) == ("v1", "v2")
    assert store.get(v1.id).id == v1.id
    assert store.get(v2.id[:6]).id == v2.id
    assert v1.id != v2.id and len(v1.id) == 64


def test_same_content_gives_the_same_id(tmp_path):
    a = irpo_data.init_store(tmp_path / "a")
    b = irpo_data.init_store(tmp_path / "b")
    assert reach_version(a, [(1, 4), (3, 2)]).id == reach_version(b, [(1, 4), (3, 2)]).id


def test_ambiguous_prefix_lists_candidates(store):
    # Two ids sharing a 4-character prefix are a 1-in-65536 event; make the refs by hand.
    for name, vid in (("a", "abcd" + "1" * 60), ("b", "abcd" + "2" * 60)):
        (store.root / "versions" / vid).mkdir()
        (store.root / "versions" / vid / "manifest.json").write_text("{}")
        (store.root / "refs" / name).write_text(vid)
    listed = r"ambiguous: abcd11111111 \(a\), abcd22222222 \(b\)"
    with pytest.raises(AmbiguousVersion, match=listed):
        store.resolve("abcd")
    assert store.resolve("abcd1") == "abcd" + "1" * 60
    with pytest.raises(VersionNotFound):
        store.resolve("abc")  # shorter than 4 characters: never a prefix


def test_unknown_version_names_the_known_ones(store):
    reach_version(store, [(1, 4)])
    with pytest.raises(VersionNotFound, match="known names: v1"):
        store.get("v9")


def test_name_that_exists_is_refused_and_nothing_written(store):
    reach_version(store, [(1, 4)], name="best")
    before = sorted(p.name for p in (store.root / "segments").iterdir())
    with pytest.raises(NameExists, match="'best'"):
        reach_version(store, [(2, 4)], name="best")
    assert sorted(p.name for p in (store.root / "segments").iterdir()) == before
    reach_version(store, [(2, 4)])
    with pytest.raises(InvalidData, match="given automatically"):
        store.tag("best", "v1")
    with pytest.raises(InvalidData, match="given automatically"):
        store.tag("best", "v7")
    with pytest.raises(InvalidData, match="given automatically"):
        reach_version(store, [(3, 4)], name="v9")


def test_tag_gives_a_second_name(store):
    v1 = reach_version(store, [(1, 4)])
    store.tag("v1", "best")
    assert store.get("best").id == v1.id
    assert store.get("v1").names == ["v1", "best"]
    v2 = reach_version(store, [(1, 3)], seed=4)
    assert v2.name == "v2"
    # one read of refs/ names every version the same way as asking each one
    listed = {v.id: v.names for v in store.list_versions()}
    assert listed == {v1.id: ["v1", "best"], v2.id: ["v2"]}
    assert {i: store.name_index()[i] for i in listed} == listed


def test_a_version_and_a_policy_may_share_a_name(store):
    v1 = reach_version(store, [(1, 4)])
    store.tag("v1", "best")
    staged = store.policies.staging()
    (staged / "weights.pt").write_bytes(b"not really weights")
    policy = store.policies.commit(staged, {"algo": "bc", "task": "reach"}, "best")
    index = store.name_index()
    assert index[v1.id] == ["v1", "best"] and index[policy.id] == ["best"]


def test_metrics_computed_at_ingest(store):
    ep = goal_episode(reach_cell_goal(5), 6, reward=-1.0, success=True)
    v = store.ingest([ep], task="reach", op="test")
    row = v.episodes().to_pylist()[0]
    assert row["length"] == 6 and row["return"] == -6.0 and row["success"] is True
    assert row["goal_key"] == 5
    np.testing.assert_allclose(row["goal"], reach_cell_goal(5), atol=1e-6)
    from irpo_data.task.indicators import smoothness

    assert row["smoothness"] == pytest.approx(smoothness(ep.action))


def test_success_falls_back_to_terminated(store):
    ep = flat_episode(5)
    ep.terminated[-1] = True
    ep.truncated[-1] = False
    v = store.ingest([ep, flat_episode(4, seed=2)], task="halfcheetah", op="test")
    assert v.episodes().column("success").to_pylist() == [True, False]


def test_smoothness_formula_by_hand():
    from irpo_data.task.indicators import smoothness

    a = np.array([[1.0], [-1.0], [1.0], [-1.0]])
    # FFT = [0, 0, 4, 0]; amps = 2/4 * |FFT|[0:2] = [0, 0]; Sm = 0
    assert smoothness(a) == 0.0
    b = np.array([[0.0], [1.0], [0.0], [-1.0]])
    # FFT = [0, -2j, 0, 2j]; amps = [0, 1]; weights linspace(0,1,2) = [0, 1]; Sm = mean([0, 1])
    assert smoothness(b) == pytest.approx(0.5)
    assert smoothness(np.ones((1, 2))) == 0.0


def test_to_numpy_is_contiguous_in_episode_order(store):
    eps = [flat_episode(n, seed=n) for n in (3, 7, 2)]
    v = store.ingest(eps, task="halfcheetah", op="test")
    out = v.to_numpy(["obs", "action", "reward", "terminated"])
    np.testing.assert_array_equal(out["obs"], np.concatenate([e.obs[:-1] for e in eps]))
    np.testing.assert_array_equal(out["action"], np.concatenate([e.action for e in eps]))
    assert all(a.flags.c_contiguous and a.flags.writeable for a in out.values())
    assert out["reward"].dtype == np.float32
    final = v.episodes().column("final_obs").to_pylist()
    np.testing.assert_array_equal(np.array(final, np.float32), np.stack([e.obs[-1] for e in eps]))


def test_a_version_is_a_pandas_frame_of_its_episodes_or_of_its_steps(store):
    a = reach_version(store, [(1, 4), (2, 3)])
    b = reach_version(store, [(1, 2), (3, 5)], seed=1)
    boosted = store.boost(a, b, f="neg_length")  # episodes from two segments, not in order
    assert len(boosted) == 3 and len(a) == 2
    episodes = boosted.to_pandas()
    assert list(episodes["length"]) == boosted.episodes().column("length").to_pylist()
    assert {"return", "success", "goal_key", "source"} <= set(episodes.columns)
    steps = boosted.to_pandas(steps=True)
    assert len(steps) == boosted.manifest["steps"] == sum(episodes["length"])
    uids = [u for u, n in zip(episodes["episode_uid"], episodes["length"], strict=True)
            for _ in range(n)]
    assert list(steps["episode_uid"]) == uids  # in episode order
    np.testing.assert_array_equal(steps["reward"].to_numpy(),
                                  boosted.to_numpy(["reward"])["reward"])
    np.testing.assert_array_equal(np.stack(steps["action"]),
                                  boosted.to_numpy(["action"])["action"])


def test_to_numpy_rebuilds_a_dropped_cache(store):
    v = reach_version(store, [(1, 4), (2, 3)])
    before = v.to_numpy(["obs"])
    store.gc(drop_cache=True)
    after = store.get("v1").to_numpy(["obs"])
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    with pytest.raises(InvalidData, match="unknown step column"):
        v.to_numpy(["nope"])


def test_nan_refused_with_episode_and_step_unless_allowed(store):
    eps = [flat_episode(5), flat_episode(6, seed=1)]
    eps[1].action[3, 2] = np.nan
    with pytest.raises(InvalidData, match=r"episode 1 step 3: non-finite value in action"):
        store.ingest(eps, task="halfcheetah", op="test")
    eps[0].reward[0] = np.inf
    with pytest.raises(InvalidData, match=r"episode 0 step 0.*reward.*--allow-nan"):
        store.ingest(eps, task="halfcheetah", op="test")
    assert store.list_versions() == []
    v = store.ingest(eps, task="halfcheetah", op="test", allow_nan=True)
    assert len(v) == 2


def test_goal_off_the_grid_says_which_and_by_how_much(store):
    ep = goal_episode([0.25, 0.0, 0.1], 4)
    with pytest.raises(InvalidData, match=r"x=0\.25 is 0\.09 above"):
        store.ingest([goal_episode(reach_cell_goal(0), 3), ep], task="reach", op="test")
    assert not any((store.root / "segments").iterdir())


def test_empty_dataset_and_length_mismatch(store):
    with pytest.raises(InvalidData, match="empty dataset"):
        store.ingest([], task="reach", op="test")
    ep = flat_episode(5)
    ep.reward = ep.reward[:3]
    with pytest.raises(InvalidData, match="reward has 3 rows, expected 5"):
        store.ingest([ep], task="halfcheetah", op="test")


def test_verify_names_a_half_written_file(store):
    v = reach_version(store, [(1, 4), (2, 3)])
    seg = store.segment_path(v.manifest["segments"][0])
    data = seg.read_bytes()
    seg.write_bytes(data[: len(data) // 2])
    report = store.verify()
    assert not report.ok
    assert any(seg.name in p and "checksum mismatch" in p for p in report.problems)


def test_verify_catches_an_edited_manifest(store):
    v = reach_version(store, [(1, 4)])
    path = v.folder / "manifest.json"
    m = json.loads(path.read_text())
    m["task"] = "attitude"
    path.write_text(json.dumps(m))
    assert any("does not hash to its id" in p for p in store.verify().problems)


def test_gc_removes_leftovers_only(store):
    v = reach_version(store, [(1, 4)])
    (store.root / "segments" / ".tmp-1-abc.parquet").write_bytes(b"half")
    (store.root / "segments" / ("0" * 64 + ".parquet")).write_bytes(b"orphan")
    (store.root / "versions" / ("1" * 64)).mkdir()
    report = store.verify()
    assert report.ok and len(report.leftovers) == 3
    removed = store.gc().removed
    assert len(removed) == 3
    assert store.verify().leftovers == []
    assert store.get("v1").to_numpy(["action"])["action"].shape == (4, 4)
    assert store.get(v.id).id == v.id


def test_a_checkpoint_whose_writer_died_before_its_rename_is_a_leftover(store):
    import os
    import subprocess
    import sys

    reach_version(store, [(1, 4)])
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    unfinished = [store.root / "checkpoints" / f".tmp-{dead}-abc",  # train ppo's
                  store.root / "runs" / "run-1.ckpt" / f".tmp-{dead}-def"]  # a cycle's
    writing = store.root / "checkpoints" / f".tmp-{os.getpid()}-ghi"  # a live writer's
    for folder in (*unfinished, writing):
        folder.mkdir(parents=True)
        (folder / "state.json").write_text("{\"half")  # as a Ctrl-C mid-write leaves it
    report = store.verify()
    assert report.ok, report.problems  # not a damaged checkpoint: one never committed
    assert sorted(report.leftovers) == ["checkpoints/" + unfinished[0].name,
                                        "runs/run-1.ckpt/" + unfinished[1].name]
    store.gc()
    assert not any(f.exists() for f in unfinished) and writing.is_dir()


def test_a_half_deleted_version_folder_is_never_reused(store):
    v = reach_version(store, [(1, 4)])
    (store.root / "refs" / "v1").unlink()  # as if killed before its name was written
    (v.folder / "episodes.parquet").unlink()  # and a gc killed while deleting the folder
    again = reach_version(store, [(1, 4)])
    assert again.id == v.id and store.verify().ok
    assert again.episodes().num_rows == 1


def test_reserved_and_unreadable(store):
    reach_version(store, [(1, 4)])
    with pytest.raises(InvalidData, match="reserved"):
        store.tag("v1", "policies")
    (store.root / "store.json").write_text("[1]")
    with pytest.raises(StoreNotFound, match="unreadable"):
        irpo_data.open_store(store.root)


def test_stats_count_cells_with_a_successful_demo_apart_from_cells_with_any(store):
    from tests.factories import goal_episode, reach_cell_goal

    eps = [goal_episode(reach_cell_goal(1), 5, success=True),
           goal_episode(reach_cell_goal(2), 9, seed=1, success=False),
           goal_episode(reach_cell_goal(2), 7, seed=2, success=True),
           goal_episode(reach_cell_goal(3), 50, seed=3, success=False)]
    v = store.ingest(eps, task="reach", op="test", source="test")
    s = store.stats(v)
    assert (s["goals_covered"], s["goals_succeeded"]) == (3, 2)
    assert s["coverage_successful"] == 2 / 4096
