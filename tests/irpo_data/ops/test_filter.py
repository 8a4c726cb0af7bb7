"""filter: σ_P(D) = {τ ∈ D : P(τ)} as a version over the same segments, against its definition
and against DuckDB's answer to the same WHERE."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from irpo_data.base.errors import InvalidData, SqlRefused
from tests.factories import reach_version, store_files

CELLS = [(1, 40), (2, 30), (2, 35), (3, 20), (4, 12), (4, 44), (7, 25)]


@pytest.fixture
def demos(store):
    return reach_version(store, CELLS)


def test_a_filter_shares_the_segments_and_keeps_its_lineage(store, demos):
    before = {k for k in store_files(store) if k.startswith("segments/")}
    short = store.filter(demos, "length < 36", name="short")
    assert {k for k in store_files(store) if k.startswith("segments/")} == before
    assert short.manifest["segments"] == demos.manifest["segments"]
    assert short.parents == [demos.id] and short.manifest["op"]["kind"] == "filter"
    assert short.manifest["op"]["params"]["where"] == "length < 36"
    assert [e["length"] for e in short.episodes().to_pylist()] == [30, 35, 20, 12, 25]
    arrays, whole = short.to_numpy(["action"]), demos.to_numpy(["action"])
    assert len(arrays["action"]) == 30 + 35 + 20 + 12 + 25
    assert (arrays["action"][:30] == whole["action"][40:70]).all()  # the same steps, read back
    log = store.log("short")
    assert [entry["id"] for entry in log][:2] == [short.id, demos.id]


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(threshold=st.integers(0, 50), successful=st.booleans(),
       limit=st.one_of(st.none(), st.integers(1, 8)), descending=st.booleans())
def test_the_kept_episodes_are_the_definition_and_duckdbs_answer(store, demos, threshold,
                                                                 successful, limit, descending):
    where = f"length <= {threshold}" + (" AND success" if successful else "")
    order = f"length {'DESC' if descending else 'ASC'}"
    rows = demos.episodes().to_pylist()
    expected = [r for r in rows if r["length"] <= threshold and (r["success"] or not successful)]
    expected.sort(key=lambda r: -r["length"] if descending else r["length"])  # ties: in order
    expected = expected[:limit] if limit else expected
    answer = store.sql(f"SELECT episode_uid FROM v1.episodes WHERE {where} ORDER BY {order}"
                       + (f" LIMIT {limit}" if limit else "")).column(0).to_pylist()
    if not expected:
        with pytest.raises(InvalidData, match="no episode of v1 matches"):
            store.filter(demos, where, order_by=order, limit=limit)
        return
    kept = store.filter(demos, where, order_by=order, limit=limit)
    uids = [r["episode_uid"] for r in kept.episodes().to_pylist()]
    assert uids == [r["episode_uid"] for r in expected]
    assert sorted(uids) == sorted(answer)


@pytest.mark.parametrize("where, error, message", [
    ("(SELECT count(*) FROM read_csv('/etc/passwd')) > 0", SqlRefused, "refused by the sandbox"),
    ("true) UNION SELECT 1 --", SqlRefused, "does not parse"),
    ("true; DROP TABLE episodes", SqlRefused, "does not parse"),
    ("no_such_column > 1", SqlRefused, "failed"),
    ("length > 1000", InvalidData, "no episode of v1 matches"),
    ("length > 0", InvalidData, "every episode of v1 matches"),
    ("  ", InvalidData, "--where takes a predicate"),
])
def test_a_bad_or_empty_filter_is_one_line_and_writes_nothing(store, demos, where, error,
                                                              message):
    before = store_files(store)
    with pytest.raises(error, match=message):
        store.filter(demos, where)
    assert store_files(store) == before


def test_a_limit_out_of_range_and_a_taken_name_are_refused(store, demos):
    with pytest.raises(InvalidData, match="--limit must be between 1"):
        store.filter(demos, "success", order_by="length", limit=0)
    store.tag(demos, "taken")
    with pytest.raises(Exception, match="already names"):
        store.filter(demos, "length < 30", name="taken")
