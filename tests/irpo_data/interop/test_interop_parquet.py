"""Parquet export (readable by pyarrow and DuckDB alone) and its inverse."""

from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.interop.d4rl import import_d4rl
from irpo_data.interop.parquet import export_parquet, import_parquet
from tests.factories import flat_episode, reach_version, store_files
from tests.irpo_data.interop.interop_factories import make_d4rl_file


def same_steps(a, b) -> None:
    cols = [c for c in a.columns() if c != "obs"]
    assert cols == [c for c in b.columns() if c != "obs"]
    x, y = a.to_numpy(cols), b.to_numpy(cols)
    for c in cols:
        assert x[c].dtype == y[c].dtype and x[c].tobytes() == y[c].tobytes(), c


def same_episodes(a, b) -> None:
    keep = ["episode_uid", "length", "goal", "goal_key", "return", "success", "smoothness",
            "final_obs"]
    assert a.episodes().select(keep).equals(b.episodes().select(keep))


def test_export_is_readable_by_duckdb_and_pyarrow(store, tmp_path):
    v = reach_version(store, [(0, 3), (17, 5), (4000, 2)])
    paths = export_parquet(v, tmp_path / "out")
    assert [p.name for p in paths] == ["steps.parquet", "episodes.parquet"]
    steps = str(tmp_path / "out" / "steps.parquet")
    con = duckdb.connect()
    assert con.execute(f"SELECT count(*) FROM '{steps}'").fetchone()[0] == 10
    rows = con.execute(
        f"SELECT episode_index, count(*), max(t) FROM '{steps}' GROUP BY 1 ORDER BY 1"
    ).fetchall()
    assert rows == [(0, 3, 2), (1, 5, 4), (2, 2, 1)]
    goal = con.execute(f"SELECT obs.desired_goal FROM '{steps}' LIMIT 1").fetchone()[0]
    assert len(goal) == 3
    eps = str(tmp_path / "out" / "episodes.parquet")
    assert con.execute(f"SELECT list(goal_key ORDER BY episode_index) FROM '{eps}'").fetchone()[0] \
        == [0, 17, 4000]
    table = pq.read_table(steps)
    assert table.column("episode_index").to_pylist() == [0] * 3 + [1] * 5 + [2] * 2
    assert pq.read_table(eps).column("row_start").to_pylist() == [0, 3, 8]


@pytest.mark.parametrize("kind", ["reach", "flat", "d4rl"])
def test_round_trip(store, tmp_path, kind):
    if kind == "reach":
        v = reach_version(store, [(3, 4), (9, 6)])
    elif kind == "flat":
        eps = [flat_episode(n, seed=n) for n in (3, 8, 1)]
        for ep in eps:  # the store keeps float64 as given
            ep.obs, ep.reward = ep.obs.astype(np.float64), ep.reward.astype(np.float64)
        v = store.ingest(eps, task="halfcheetah", op="test")
    else:
        v = import_d4rl(store, make_d4rl_file(tmp_path, (3, 4), goal_dim=2, unfinished=2))
    export_parquet(v, tmp_path / "out")
    back = import_parquet(store, tmp_path / "out")
    assert back.task == v.task and back.spec == v.spec
    same_steps(v, back)
    same_episodes(v, back)
    params = back.manifest["op"]["params"]
    assert params["format"] == "parquet" and params["exported_from"] == v.id


def test_a_version_over_several_segments_exports_in_its_own_order(store, tmp_path):
    a = store.ingest([flat_episode(n, seed=n) for n in (2, 3)], task=None, op="test")
    b = store.ingest([flat_episode(n, seed=10 + n) for n in (4, 1)], task=None, op="test")
    mixed = store.commit(pa.concat_tables([b.episodes(), a.episodes()]), spec=a.spec, task=None,
                         op="test", parents=[a.id, b.id])
    export_parquet(mixed, tmp_path / "out")
    steps = pq.read_table(tmp_path / "out" / "steps.parquet")
    assert steps.column("episode_index").to_pylist() == [0] * 4 + [1] + [2] * 2 + [3] * 3
    got = np.stack(steps.column("obs").to_numpy(zero_copy_only=False))
    assert got.tobytes() == mixed.to_numpy(["obs"])["obs"].tobytes()
    same_steps(mixed, import_parquet(store, tmp_path / "out"))


def test_refusals(store, tmp_path):
    v = reach_version(store, [(1, 2)])
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(NameExists, match="not an empty folder"):
        export_parquet(v, tmp_path / "full")
    with pytest.raises(InvalidData, match="no steps.parquet or episodes.parquet"):
        import_parquet(store, tmp_path / "nothing")
    pq.write_table(pa.table({"a": [1]}), tmp_path / "full" / "steps.parquet")
    pq.write_table(pa.table({"a": [1]}), tmp_path / "full" / "episodes.parquet")
    with pytest.raises(InvalidData, match="lacks columns"):
        import_parquet(store, tmp_path / "full")


def test_a_killed_export_s_temporary_does_not_block_the_next(store, tmp_path):
    from irpo_data.base.fsutil import TMP_PREFIX
    from irpo_data.base.outputs import MARK
    from irpo_data.interop.parquet import export_parquet
    from tests.factories import reach_version

    out = tmp_path / "out"
    out.mkdir()
    (out / f"{TMP_PREFIX}999999999-0123456789ab.parquet").write_bytes(b"half a file")
    v = reach_version(store, [(1, 4)])
    paths = export_parquet(v, out)
    assert sorted(p.name for p in out.iterdir()) == sorted([MARK, *(p.name for p in paths)])


@pytest.mark.parametrize("writer", ["duckdb", "lists"])
def test_an_export_rewritten_by_duckdb_or_with_plain_lists_imports_the_same_arrays(
        store, tmp_path, writer):
    """DuckDB's COPY drops the metadata and writes array columns as lists; pandas (through
    pyarrow) writes lists too: the import infers the shapes from the data."""
    v = reach_version(store, [(1, 5), (2, 6), (3, 4)])
    export_parquet(v, tmp_path / "out")
    again = tmp_path / "again"
    again.mkdir()
    for name in ("steps.parquet", "episodes.parquet"):
        if writer == "duckdb":
            src, dst = tmp_path / "out" / name, again / name
            duckdb.sql(f"COPY (SELECT * FROM read_parquet('{src}')) TO '{dst}' (FORMAT parquet)")
        else:
            table = pq.read_table(tmp_path / "out" / name)
            plain = pa.schema([f.with_type(_as_lists(f.type)) for f in table.schema])
            pq.write_table(table.cast(plain).replace_schema_metadata(None), again / name)
    w = import_parquet(store, again, task="reach")
    assert len(w) == len(v)
    a, b = v.to_numpy(["obs", "action", "reward"]), w.to_numpy(["obs", "action", "reward"])
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
        assert a[key].dtype == b[key].dtype


def _as_lists(kind):
    if pa.types.is_fixed_size_list(kind):
        return pa.list_(kind.value_type)
    if pa.types.is_struct(kind):
        return pa.struct([f.with_type(_as_lists(f.type)) for f in kind])
    return kind


def test_a_list_column_of_ragged_lists_is_refused(store, tmp_path):
    export_parquet(reach_version(store, [(1, 5)]), tmp_path / "out")
    table = pq.read_table(tmp_path / "out" / "steps.parquet")
    actions = table.column("action").to_pylist()
    actions[2] = actions[2][:-1]
    ragged = table.set_column(table.schema.get_field_index("action"), "action",
                              pa.array(actions, pa.list_(pa.float32())))
    pq.write_table(ragged.replace_schema_metadata(None), tmp_path / "out" / "steps.parquet")
    before = store_files(store)
    with pytest.raises(InvalidData, match="lists of lengths"):
        import_parquet(store, tmp_path / "out", task="reach")
    assert store_files(store) == before
