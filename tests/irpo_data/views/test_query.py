"""SQL over versions, its sandbox, stats and diff against numbers computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from irpo_data.base.errors import SqlRefused
from irpo_data.ops.stats import diff, stats
from tests.factories import reach_version, store_files, wait_for_query


@pytest.fixture
def two_versions(store):
    reach_version(store, [(1, 40), (2, 30), (2, 35), (3, 20)])
    reach_version(store, [(2, 25), (5, 10), (1, 40), (1, 39), (5, 9)], seed=100)
    store.boost("v1", "v2")
    return store


def test_each_version_is_a_schema(two_versions):
    s = two_versions
    rows = s.sql("SELECT goal_key, length FROM v3.episodes ORDER BY length DESC").to_pylist()
    assert [r["length"] for r in rows] == [39, 30, 25, 20, 9]
    assert s.sql("SELECT count(*) AS n FROM v1.steps").to_pylist() == [{"n": 125}]
    per_episode = s.sql(
        "SELECT episode_uid, count(*) AS n FROM v3.steps GROUP BY 1 ORDER BY n").to_pylist()
    assert [r["n"] for r in per_episode] == [9, 20, 25, 30, 39]
    versions = s.sql("SELECT name, op, episodes FROM versions ORDER BY created").to_pylist()
    assert [v["name"] for v in versions] == ["v1", "v2", "v3"]
    lineage = s.sql("SELECT count(*) AS n FROM lineage").to_pylist()
    assert lineage == [{"n": 2}]


def test_quoted_names_work(store):
    reach_version(store, [(1, 4)], name="my-run")
    assert store.sql('SELECT count(*) AS n FROM "my-run".episodes').to_pylist() == [{"n": 1}]


@pytest.mark.parametrize("query, message", [
    ("COPY (SELECT 1) TO '/tmp/out.csv'", "COPY"),
    ("ATTACH '/tmp/other.db'", "ATTACH"),
    ("INSTALL httpfs", "INSTALL"),
    ("LOAD httpfs", "LOAD"),
    ("SET threads = 1", "SET"),
    ("PRAGMA version", "PRAGMA"),
    ("SELECT 1; COPY (SELECT 1) TO '/tmp/out.csv'", "2 statements"),
    ("SELECT * FROM read_csv('/etc/passwd')", "sandbox"),
    ("SELECT * FROM read_text('/etc/hostname')", "sandbox"),
    ("SELECT * FROM glob('/*')", "sandbox"),
    ("SELECT * FROM read_parquet('/tmp/*.parquet')", "sandbox"),
    ("CREATE TABLE t AS SELECT 1", "CREATE"),
    ("SELEC 1", "does not parse"),
])
def test_sandbox_refuses_escapes(two_versions, query, message, tmp_path):
    s = two_versions
    before = store_files(s)
    with pytest.raises(SqlRefused, match=message):
        s.sql(query)
    assert store_files(s) == before
    assert s.verify().ok


def test_stats_against_hand_computation(two_versions):
    v3 = two_versions.get("v3")
    lengths = np.array([30, 20, 25, 39, 9], dtype=float)
    got = stats(v3)
    assert got["episodes"] == 5 and got["steps"] == int(lengths.sum())
    assert got["length_mean"] == pytest.approx(lengths.mean())
    assert got["length_std"] == pytest.approx(lengths.std())
    assert got["return_mean"] == pytest.approx(-lengths.mean())  # reward -1 per step
    assert got["success_rate"] == 1.0
    assert got["goals_covered"] == 4 and got["goal_cells"] == 4096
    for key in ("smoothness_mean", "smoothness_std"):
        assert np.isfinite(got[key])


def test_diff_cell_by_cell(two_versions):
    s = two_versions
    d = diff(s.get("v1"), s.get("v3"))
    assert (d["cells_added"], d["cells_removed"], d["cells_replaced"], d["cells_kept"]) == (
        1, 0, 2, 1)
    # shared cells 1, 2, 3: before mean f per cell (-40, -32.5, -20), after (-39, -27.5, -20)
    assert d["f_shared_before"] == pytest.approx(np.mean([-40, -32.5, -20]))
    assert d["f_shared_after"] == pytest.approx(np.mean([-39, -27.5, -20]))


def test_difficulty_histogram_on_attitude(store):
    from irpo_data.task.card import load_task
    from tests.factories import goal_episode

    card = load_task("attitude")
    goals = card.grid.centers([0, 100, 25000, 50714])
    v = store.ingest([goal_episode(g, 5, seed=i) for i, g in enumerate(goals)],
                     task="attitude", op="test")
    hist = stats(v)["difficulty_histogram"]
    assert sum(hist["counts"]) == 4
    assert sum(hist["all_goals"]) == 50715


def test_the_difficulty_chart_is_drawn_for_a_version_and_for_labelled_iterations(store, tmp_path):
    from PIL import Image

    from irpo_data.task.card import load_task
    from irpo_data.views.plots import difficulty_chart, plot_difficulty
    from tests.factories import goal_episode

    goals = load_task("attitude").grid.centers([0, 100, 25000])
    v = store.ingest([goal_episode(g, 5, seed=i) for i, g in enumerate(goals)],
                     task="attitude", op="test")
    one = plot_difficulty([v], tmp_path / "one.png")
    many = difficulty_chart([("D_0", v), ("D_1", v)], tmp_path / "many.png", size=(11, 4.5),
                            title="per iteration")
    assert Image.open(one).size[0] > 0 and Image.open(many).size[0] > Image.open(one).size[0]
    reach = reach_version(store, [(1, 5)])
    assert difficulty_chart([("D_0", reach)], tmp_path / "none.png", size=(7, 4),
                            title="t") is None
    assert not (tmp_path / "none.png").exists()


def test_the_sandbox_does_not_open_duckdbs_temp_directory(two_versions, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / ".tmp").mkdir()
    (tmp_path / ".tmp" / "secret.csv").write_text("a\n1\n")
    with pytest.raises(SqlRefused, match="sandbox"):
        two_versions.sql(f"SELECT * FROM '{tmp_path / '.tmp' / 'secret.csv'}'")


def test_steps_of_a_version_with_a_repeated_episode(store):
    v1 = reach_version(store, [(1, 3), (2, 4), (3, 5)])
    eps = v1.episodes()
    second = eps.slice(1, 1)
    import pyarrow as pa

    # three times the 4-step episode: 12 steps, as many as the segment's rows, yet not them
    repeated = pa.concat_tables([second, second, second])
    store.commit(repeated, spec=v1.spec, task="reach", op="test", name="dup")
    n = store.sql("SELECT count(*) AS n, count(DISTINCT episode_uid) AS u FROM dup.steps")
    assert n.to_pylist() == [{"n": 12, "u": 1}]


# --------------------------------------------------------------------------- bounded queries

RUNAWAY = "SELECT count(*) FROM range(1000000000000000::BIGINT)"
ENDLESS = ("WITH RECURSIVE r(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM r) "
           "SELECT count(*) FROM r")


@pytest.mark.parametrize("query", [RUNAWAY, ENDLESS])
def test_a_runaway_query_stops_at_its_timeout(store, query):
    import time

    from irpo_data.base.errors import QueryLimitExceeded
    from irpo_data.base.sandbox import QueryLimits

    started = time.monotonic()
    with pytest.raises(QueryLimitExceeded, match=r"time limit of 0.5 s \(--timeout\)"):
        store.sql(query, QueryLimits(timeout_s=0.5))
    assert time.monotonic() - started < 3


def test_a_query_past_its_memory_limit_is_stopped(store):
    from irpo_data.base.errors import QueryLimitExceeded
    from irpo_data.base.sandbox import QueryLimits

    with pytest.raises(QueryLimitExceeded, match=r"memory limit of 64MB \(--memory-limit\)"):
        store.sql("SELECT list(range) FROM range(300000000)", QueryLimits(memory_limit="64MB"))
    assert store.sql("SELECT 1 AS x").column("x").to_pylist() == [1]  # the store still answers


def test_bad_limits_are_refused(store):
    from irpo_data.base.errors import InvalidData
    from irpo_data.base.sandbox import QueryLimits

    with pytest.raises(InvalidData, match="--memory-limit takes a size"):
        store.sql("SELECT 1", QueryLimits(memory_limit="lots"))
    with pytest.raises(InvalidData, match="timeout must be > 0"):
        QueryLimits(timeout_s=0)


def test_an_sql_indicator_is_bounded_too(store, monkeypatch):
    from irpo_data.base import sandbox
    from irpo_data.base.errors import QueryLimitExceeded
    from tests.factories import goal_episode

    base = store.ingest([goal_episode((0.01, 0.01, 0.1), 3)], task="reach", op="test")
    new = store.ingest([goal_episode((0.01, 0.01, 0.1), 2)], task="reach", op="test")
    monkeypatch.setattr(sandbox, "DEFAULT_LIMITS", sandbox.QueryLimits(timeout_s=0.5))
    slow = "sql: (SELECT count(*) FROM range(1000000000000000::BIGINT)) - length"
    with pytest.raises(QueryLimitExceeded, match="indicator"):
        store.boost(base.id, new.id, f=slow)


def test_ctrl_c_stops_a_running_query_at_once(store):
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "irpo_cli.entry", "sql", RUNAWAY, "--timeout", "300",
         "--store", str(store.root)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": os.getcwd()})
    wait_for_query(proc)
    time.sleep(1)  # well inside the query
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 2.5
    assert proc.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_the_memory_limit_bounds_the_result_the_command_holds(store):
    from irpo_data.base.errors import QueryLimitExceeded
    from irpo_data.base.sandbox import QueryLimits, memory_bytes

    assert memory_bytes("100MB") == 100_000_000 and memory_bytes("1 GiB") == 2**30
    assert memory_bytes("80%") is None
    with pytest.raises(QueryLimitExceeded, match="result holds .* more than its memory limit"):
        store.sql("SELECT range AS x, repeat('a', 100) AS s FROM range(1000000)",
                  QueryLimits(memory_limit="50MB"))
    assert store.sql("SELECT 1 AS x", QueryLimits(memory_limit="50MB")).num_rows == 1


def test_a_pivot_runs_with_its_columns_named_and_is_refused_in_one_line_without(two_versions):
    s = two_versions
    rows = s.sql("SELECT * FROM (PIVOT (SELECT goal_key, success FROM v1.episodes) "
                 "ON success IN (true, false) USING count(*) GROUP BY goal_key) "
                 "ORDER BY goal_key").to_pylist()
    assert rows == [{"goal_key": 1, "true": 1, "false": 0}, {"goal_key": 2, "true": 2, "false": 0},
                    {"goal_key": 3, "true": 1, "false": 0}]
    for query in ("PIVOT v1.episodes ON success USING count(*)",
                  "SELECT * FROM (PIVOT v1.episodes ON goal_key USING count(*))"):
        with pytest.raises(SqlRefused, match=r"PIVOT without an IN list .* ON col IN \('a', 'b'\)"):
            s.sql(query)


def test_diff_counts_episodes_apart_from_cells(two_versions):
    s = two_versions
    d = s.diff("v1", "v3")
    # v1: cell 1: 40; cell 2: 30, 35; cell 3: 20. v3 (test_diff_cell_by_cell's f means) holds
    # 30 and 20 of v1 and v2's 39 (cell 1), 25 (cell 2) and 9 (cell 5, new): 2 kept, 2 removed
    # (40, 35), 3 added
    assert (d["episodes_kept"], d["episodes_removed"], d["episodes_added"]) == (2, 2, 3)
    assert (d["episodes_a"], d["episodes_b"]) == (4, 5)
    cells = s.diff_cells("v1", "v3").to_pylist()
    assert [(c["goal_key"], c["change"], c["episodes_a"], c["episodes_b"]) for c in cells] == [
        (1, "replaced", 1, 1), (2, "replaced", 2, 2), (3, "kept", 1, 1), (5, "added", 0, 1)]
    assert cells[1]["f_a"] == pytest.approx(-32.5) and cells[1]["f_b"] == pytest.approx(-27.5)
    assert cells[3]["f_a"] is None


def test_diff_of_single_goal_data_is_one_cell_and_counts_its_episodes(store):
    from tests.factories import flat_episode

    a = store.ingest([flat_episode(10 + i, seed=i) for i in range(6)], task="halfcheetah",
                     op="import")
    b = store.ingest([flat_episode(20 + i, seed=50 + i) for i in range(3)], task="halfcheetah",
                     op="import")
    boosted = store.boost(a, b, f="return", key="none")
    counts = boosted.manifest["op"]["params"]  # the boost's own count, in episodes
    d = store.diff(a, boosted, f="return")
    assert (d["cells_added"], d["cells_removed"]) == (0, 0)
    assert d["cells_replaced"] + d["cells_kept"] == 1  # one cell: the whole set
    assert d["episodes_kept"] == counts["kept"]
    assert d["episodes_removed"] == d["episodes_added"] == counts["replaced"] + counts["added"]
    assert d["episodes_a"] == 6 and d["episodes_b"] == len(boosted)
    (cell,) = store.diff_cells(a, boosted, f="return").to_pylist()
    assert cell["goal_key"] is None and (cell["episodes_a"], cell["episodes_b"]) == (6, 6)


def test_a_success_rate_is_given_only_where_the_task_defines_success(store):
    from tests.factories import flat_episode

    cheetah = store.ingest([flat_episode(5), flat_episode(6, seed=1)], task="halfcheetah",
                           op="import")
    reach = reach_version(store, [(1, 4), (2, 5)])
    one_cell = store.stats(cheetah)  # measured by its return: no success, no cells
    assert not {"success_rate", "goals_covered", "goals_succeeded", "coverage"} & set(one_cell)
    assert one_cell["return_min"] <= one_cell["return_mean"] <= one_cell["return_max"]
    assert store.stats(reach)["success_rate"] == 1.0
    got = store.stats(reach)
    assert (got["goals_covered"], got["goals_succeeded"]) == (2, 2)
