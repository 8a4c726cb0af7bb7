"""``sql_preview``: the first rows of a query through DuckDB alone, equal to the Arrow result."""

from __future__ import annotations

import pytest

from irpo_data.base.errors import SqlRefused
from irpo_data.core.records import Rows
from irpo_data.views import sql as sqlview
from tests.factories import reach_version


@pytest.fixture
def two_versions(store):
    reach_version(store, [(1, 5), (2, 6), (3, 7)])
    reach_version(store, [(1, 3), (4, 9)], seed=1)
    store.boost("v1", "v2")
    return store


@pytest.mark.parametrize("query", [
    "SELECT * FROM v1.episodes ORDER BY episode_uid",
    "SELECT episode_uid, t, action, reward FROM v2.steps ORDER BY episode_uid, t",
    "SELECT * FROM versions ORDER BY id",
    "SELECT child, parent FROM lineage",
    "SELECT * FROM range(120) r(x)",
    "SELECT * FROM names ORDER BY name",
])
@pytest.mark.parametrize("rows", [1, 4, 50])
def test_the_preview_is_the_head_of_the_arrow_result(two_versions, query, rows):
    s = two_versions
    full = s.sql(query)
    preview = s.sql_preview(query, rows)
    assert preview.columns == full.column_names
    assert preview.total == full.num_rows
    assert preview.rows == full.slice(0, rows).to_pylist()


def test_values_python_cannot_hold_are_shown_as_duckdbs_text(store):
    preview = store.sql_preview("SELECT 'infinity'::TIMESTAMP AS t, 1.5::DECIMAL(9, 2) AS d, "
                                "INTERVAL 2 DAY AS i, 7 AS n", 5)
    assert preview.rows == [{"t": "infinity", "d": "1.50", "i": "2 days", "n": 7}]


def test_the_preview_is_refused_as_the_query_is(two_versions):
    with pytest.raises(SqlRefused, match="one SELECT"):
        two_versions.sql_preview("SELECT 1; SELECT 2", 5)
    with pytest.raises(SqlRefused, match="sandbox"):
        two_versions.sql_preview("SELECT * FROM read_csv('/etc/passwd')", 5)


def test_many_rows_load_through_arrow_as_few_load_bound(monkeypatch):
    import duckdb

    columns = (("id", "VARCHAR"), ("names", "VARCHAR[]"), ("n", "BIGINT"), ("x", "DOUBLE"))
    rows = [{"id": str(i), "names": [f"a{i}"] * (i % 3), "n": i if i % 5 else None,
             "x": i / 7 if i % 4 else None} for i in range(40)]
    tables = []
    for bound in (1000, 10):  # bound as structs, then through Arrow
        monkeypatch.setattr(sqlview, "ROWS_BOUND", bound)
        con = duckdb.connect()
        sqlview.load_rows(con, "t", Rows(columns, rows))
        tables.append((con.execute("DESCRIBE t").fetchall(),
                       con.execute("SELECT * FROM t ORDER BY n NULLS FIRST, id").fetchall()))
    assert tables[0] == tables[1]
    assert len(tables[0][1]) == 40
