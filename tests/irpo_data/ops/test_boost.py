"""↑_f against a plain-Python implementation of the paper's definition."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irpo_data.base.errors import InvalidData, SchemaMismatch, SqlRefused
from irpo_data.ops.boost import merge
from tests.factories import flat_episode, reach_version

F_VALUES = {
    "neg_length": lambda e: -e["length"],
    "return": lambda e: e["return"],
    "neg_smoothness": lambda e: -e["smoothness"],
    "none": lambda e: 0.0,
    "sql: -length + 10*success": lambda e: -e["length"] + 10 * int(e["success"]),
}


def reference_boost(base: list[dict], new: list[dict], f, key: str) -> list[dict]:
    """The operator trajectory by trajectory: D ↑ τ = D \\ {τ'} ∪ {τ} if f(τ') < f(τ) for the
    worst τ' (the latest among equally bad ones); an uncovered cell takes τ."""
    cell_of = (lambda e: e["goal_key"]) if key == "goal" else (lambda e: None)
    kept = [(0, i, e) for i, e in enumerate(base)]  # (side, order, episode)
    for j, tau in enumerate(new):
        in_cell = [k for k in kept if cell_of(k[2]) == cell_of(tau)]
        if not in_cell:
            kept.append((1, j, tau))
            continue
        worst = min(in_cell, key=lambda k: (f(k[2]), -k[0], -k[1]))
        if f(worst[2]) < f(tau):
            kept.remove(worst)
            kept.append((1, j, tau))
    return [e for _, _, e in sorted(kept, key=lambda k: (k[0], k[1]))]


def episodes_table(rows: list[dict]) -> pa.Table:
    schema = pa.schema([("episode_uid", pa.string()), ("goal_key", pa.int64()),
                        ("length", pa.int64()), ("return", pa.float64()),
                        ("smoothness", pa.float64()), ("success", pa.bool_()),
                        ("source", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)


def episode_rows(prefix: str):
    row = st.fixed_dictionaries({
        "goal_key": st.integers(0, 3),
        "length": st.integers(1, 4),
        "return": st.sampled_from([-1.0, 0.0, 0.5, 2.0]),
        "smoothness": st.sampled_from([0.0, 0.1, 0.3]),
        "success": st.booleans(),
    })
    return st.lists(row, max_size=12).map(
        lambda rows: [r | {"episode_uid": f"{prefix}{i}", "source": prefix}
                      for i, r in enumerate(rows)]
    )


@settings(max_examples=150, deadline=None)
@given(base=episode_rows("b"), new=episode_rows("n"), f=st.sampled_from(sorted(F_VALUES)),
       key=st.sampled_from(["goal", "none"]))
def test_merge_equals_the_definition(base, new, f, key):
    got = merge(episodes_table(base), episodes_table(new), f=f, key=key)
    expected = reference_boost(base, new, F_VALUES[f], key)
    assert got.column("episode_uid").to_pylist() == [e["episode_uid"] for e in expected]
    assert got.column("success").type == pa.bool_()


def test_none_keeps_covered_cells_and_adds_new_ones():
    base = [{"episode_uid": "b0", "goal_key": 1, "length": 40, "return": 0.0,
             "smoothness": 0.0, "success": True, "source": "b"}]
    new = [dict(base[0], episode_uid="n0", length=5), dict(base[0], episode_uid="n1", goal_key=2)]
    got = merge(episodes_table(base), episodes_table(new), f="none")
    assert got.column("episode_uid").to_pylist() == ["b0", "n1"]


def test_tie_keeps_the_old_trajectory():
    base = [{"episode_uid": "b0", "goal_key": 1, "length": 10, "return": 0.0,
             "smoothness": 0.0, "success": True, "source": "b"}]
    new = [dict(base[0], episode_uid="n0")]
    got = merge(episodes_table(base), episodes_table(new), f="neg_length")
    assert got.column("episode_uid").to_pylist() == ["b0"]


def test_boost_commits_counts_lineage_and_copies_no_steps(store):
    v1 = reach_version(store, [(1, 40), (2, 30), (2, 35), (3, 20)])
    v2 = reach_version(store, [(2, 25), (5, 10), (1, 40), (1, 39), (5, 9)], seed=100,
                       source="policy:p")
    segments_before = sorted(p.name for p in (store.root / "segments").iterdir())
    v3 = store.boost("v1", "v2", f="neg_length")
    params = v3.manifest["op"]["params"]
    assert (params["kept"], params["replaced"], params["added"]) == (2, 2, 1)
    assert v3.parents == [v1.id, v2.id]
    assert params["f"] == "neg_length" and params["key"] == "goal"
    assert sorted(p.name for p in (store.root / "segments").iterdir()) == segments_before
    assert set(v3.manifest["segments"]) == set(v1.manifest["segments"]) | set(
        v2.manifest["segments"])
    rows = store.sql("SELECT source, count(*) AS n FROM v3.episodes GROUP BY 1 ORDER BY 1")
    assert rows.to_pylist() == [{"source": "policy:p", "n": 3}, {"source": "test", "n": 2}]
    n_steps = store.sql("SELECT count(*) AS n FROM v3.steps").to_pylist()
    assert n_steps == [{"n": 30 + 20 + 25 + 39 + 9}]
    steps = v3.to_numpy(["action"])["action"]
    assert steps.shape == (123, 4)
    assert store.verify().ok


def test_boost_steps_match_the_source_episodes(store):
    v1 = reach_version(store, [(1, 4), (2, 3)])
    v2 = reach_version(store, [(2, 2), (7, 5)], seed=9)
    v3 = store.boost(v1.id, v2.id[:8])
    got = v3.to_numpy(["action"])["action"]
    a1, a2 = v1.to_numpy(["action"])["action"], v2.to_numpy(["action"])["action"]
    expected = np.concatenate([a1[:4], a2[:2], a2[2:7]])
    np.testing.assert_array_equal(got, expected)


def test_boost_refuses_different_tasks(store):
    reach_version(store, [(1, 4)])
    store.ingest([flat_episode(5)], task="halfcheetah", op="test")
    with pytest.raises(SchemaMismatch, match="tasks differ"):
        store.boost("v1", "v2")


def test_boost_refuses_different_shapes(store):
    from tests.factories import goal_episode, reach_cell_goal

    reach_version(store, [(1, 4)])
    store.ingest([goal_episode(reach_cell_goal(1), 4, action_dim=3)], task="reach", op="test")
    with pytest.raises(SchemaMismatch, match="action differs"):
        store.boost("v1", "v2")


def test_boost_key_goal_needs_a_grid(store):
    store.ingest([flat_episode(5)], task="halfcheetah", op="test")
    store.ingest([flat_episode(6, seed=1)], task="halfcheetah", op="test")
    with pytest.raises(InvalidData, match="--key none"):
        store.boost("v1", "v2", key="goal")
    v3 = store.boost("v1", "v2", f="return", key="none")
    assert len(v3) == 1


def test_boost_refuses_nan_indicator(store):
    reach_version(store, [(1, 4)])
    reach_version(store, [(1, 3)], seed=3)
    with pytest.raises(InvalidData, match="NULL or NaN"):
        store.boost("v1", "v2", f="sql: CASE WHEN length = 3 THEN 'nan'::DOUBLE ELSE 1 END")


@pytest.mark.parametrize("expr", [
    "1) FROM episodes; COPY (SELECT 1) TO '/tmp/x.csv' --",
    "(SELECT count(*) FROM read_csv('/etc/passwd'))",
])
def test_indicator_expression_is_sandboxed(store, expr):
    reach_version(store, [(1, 4)])
    reach_version(store, [(1, 3)], seed=3)
    with pytest.raises((SqlRefused, InvalidData)):
        store.boost("v1", "v2", f=f"sql: {expr}")
    assert [v.name for v in store.list_versions()] == ["v1", "v2"]


def test_boost_refuses_different_extra_step_columns(store):
    a, b = flat_episode(4), flat_episode(5, seed=1)
    b.extra = {"infos_qpos": np.zeros((5, 2), np.float32)}
    store.ingest([a], task="halfcheetah", op="test")
    store.ingest([b], task="halfcheetah", op="test")
    with pytest.raises(SchemaMismatch, match="extra differs"):
        store.boost("v1", "v2", key="none")
