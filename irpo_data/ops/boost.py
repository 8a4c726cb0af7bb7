"""Demonstration boosting ↑_f (paper §4.2, Algorithm 1, App. F) as one DuckDB merge.

The paper's operator, per trajectory::

    D ↑_f τ = (D \\ {τ'}) ∪ {τ}   if some τ' ∈ D has f(τ') < f(τ)   (τ' the worst of D)
            = D                   otherwise
    D ↑_f {τ1 … τm} = ((D ↑_f τ1) ↑_f τ2) … ↑_f τm

applied per goal cell (``key="goal"``) or over the whole dataset as one cell (``key="none"``),
where a cell not covered by D takes its first new trajectory. Applied one by one, in order, this
leaves in each cell the ``k = max(#base in cell, 1)`` best trajectories of base ∪ new under the
order "f descending, then base before new, then earlier before later": a newcomer enters only when
strictly better than the worst kept one, and among equally bad ones the latest goes first. So the
whole merge is one window over the cell, ranked by (f desc, side, ord), keeping rank ≤ k.
``f = none`` (f ≡ 0) keeps every covered cell as it is and only fills new cells.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.base.sandbox import lock_down, run_apart, run_bounded, shown, sql_path
from irpo_data.core.schema import compare_specs
from irpo_data.task.indicators import f_input, indicator_sql

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

KEYS = ("goal", "none")

BOOST_SQL = """
WITH sides AS (
    SELECT {cell} AS cell, ord, 0 AS side, CAST({f} AS DOUBLE) AS f FROM {base}
    UNION ALL
    SELECT {cell} AS cell, ord, 1 AS side, CAST({f} AS DOUBLE) AS f FROM {new}
),
ranked AS (
    SELECT side, ord,
        sum(CASE WHEN side = 0 THEN 1 ELSE 0 END) OVER (PARTITION BY cell) AS base_in_cell,
        row_number() OVER (PARTITION BY cell ORDER BY f DESC, side, ord) AS rank_in_cell
    FROM sides
)
SELECT side, ord, base_in_cell
FROM ranked
WHERE rank_in_cell <= greatest(base_in_cell, 1)
ORDER BY side, ord
"""
"""The merge ranks only (cell, f, side, ord): the episodes' other columns never enter DuckDB, and
the kept rows are taken from the two tables afterwards."""


def boost(
    store: StoreCore, base: str | Version, new: str | Version, f: str | None = None,
    key: str | None = None, name: str | None = None,
) -> Version:
    """``base ↑_f new`` as a new version over the same segments (no step data is copied).

    ``f`` and ``key`` default to the task card's (``neg_length`` per goal cell for reach and
    attitude; ``return`` over the whole set for the single-goal tasks)."""
    b, n = store.get(base), store.get(new)
    store.check_new_name(name)
    card = b.card
    f = f or (card.default_f if card else "neg_length")
    key = key or (card.default_key if card else "none")
    if key not in KEYS:
        raise InvalidData(f"unknown key {key!r}; use 'goal' (per goal cell) or 'none'")
    check_compatible(b, n, key)
    files = (b.episodes_file(), n.episodes_file())  # checked against their checksums
    with ThreadPoolExecutor(1) as pool:  # pyarrow reads the whole tables while DuckDB ranks
        tables = pool.submit(lambda: (b.episodes(), n.episodes()))
        try:
            chosen = choose(*files, f=f, key=key)
        finally:
            base_eps, new_eps = tables.result()
    episodes = take_chosen(base_eps, new_eps, chosen)
    counts = _counts(chosen)
    return store.commit(
        episodes, spec=b.spec, task=b.task, op="boost",
        params={"f": f, "key": key, "base": b.id, "new": n.id, **counts},
        parents=[b.id, n.id], name=name,
    )


def merge(base: pa.Table, new: pa.Table, f: str = "neg_length", key: str = "goal") -> pa.Table:
    """``base ↑_f new`` of two episodes tables: the kept episodes, base's first in their order,
    then new's in theirs."""
    return take_chosen(base, new, choose(base, new, f=f, key=key))


def choose(base: pa.Table | Path, new: pa.Table | Path, f: str = "neg_length",
           key: str = "goal") -> pa.Table:
    """Run :data:`BOOST_SQL`: the kept episodes as (side, ord, base_in_cell) rows, side 0 for
    base and 1 for new, ``ord`` the row in that side's table, ordered by side then ord.

    ``base`` and ``new`` are episodes tables, or their Parquet files: DuckDB then reads only the
    columns that the cell and f need. It runs in a process of its own, which the time limit
    kills (:func:`~irpo_data.base.sandbox.run_apart`), planning included."""
    return run_apart(lambda _warn: _choose_here(base, new, f, key),
                     what=f"indicator {shown(f)}")


def _choose_here(base: pa.Table | Path, new: pa.Table | Path, f: str, key: str) -> pa.Table:
    """:func:`choose` in this process (run by it in one of its own)."""
    f_sql = indicator_sql(f)
    con = duckdb.connect(":memory:")
    readable = []
    for name, source in (("base_episodes", base), ("new_episodes", new)):
        if isinstance(source, Path):
            con.execute(f"CREATE VIEW {name} AS SELECT * EXCLUDE (file_row_number), "
                        f"file_row_number AS ord FROM read_parquet({sql_path(source)}, "
                        "file_row_number = true)")
            readable.append(source.parent)
        else:
            con.register(name, _with_order(source))
    try:
        lock_down(con, readable=readable)
        _refuse_missing_f(con, f_sql, f)
        cell = "goal_key" if key == "goal" else "NULL"
        query = BOOST_SQL.format(f=f_sql, cell=cell, base=f_input("base_episodes"),
                                 new=f_input("new_episodes"))
        arrays = run_bounded(con, lambda: con.execute(query).fetchnumpy(),
                             what=f"indicator {shown(f)}")
        return pa.table({k: np.asarray(v) for k, v in arrays.items()})
    except duckdb.Error as e:
        raise InvalidData(f"indicator {shown(f)} failed: {str(e).splitlines()[0]}") from None
    finally:
        con.close()


def take_chosen(base: pa.Table, new: pa.Table, chosen: pa.Table) -> pa.Table:
    """The chosen rows of each side, in their order: one mask filter per side (a sequential
    copy; cheaper than a gather, and the rows of a side are kept in order anyway)."""
    side = chosen.column("side").to_numpy()
    ords = chosen.column("ord").to_numpy()
    parts = []
    for s, table in enumerate((base, new)):
        mask = np.zeros(table.num_rows, bool)
        mask[ords[side == s]] = True
        parts.append(table.filter(pa.array(mask)))
    return pa.concat_tables(parts, promote_options="default")


def check_compatible(b: Version, n: Version, key: str) -> None:
    """Refuse versions of different tasks, step schemas or grids, naming the difference."""
    names = (b.label, n.label)
    if b.task != n.task:
        raise SchemaMismatch(f"tasks differ: {names[0]} is {b.task!r}, {names[1]} is {n.task!r}")
    compare_specs(b.spec, n.spec, names)
    if b.manifest.get("grid") != n.manifest.get("grid"):
        raise SchemaMismatch(f"goal grids differ between {names[0]} and {names[1]}")
    if key == "goal":
        for v, label in ((b, names[0]), (n, names[1])):
            if pq.read_table(v.episodes_file(), columns=["goal_key"]).column("goal_key").null_count:
                raise InvalidData(
                    f"{label} has episodes without a goal cell (task {v.task!r} has no grid); "
                    "use --key none"
                )


def _with_order(table: pa.Table) -> pa.Table:
    return table.append_column("ord", pa.array(np.arange(table.num_rows, dtype=np.int64)))


def _refuse_missing_f(con: duckdb.DuckDBPyConnection, f_sql: str, f: str) -> None:
    for side in ("base_episodes", "new_episodes"):
        check = (f"SELECT ord FROM (SELECT ord, CAST({f_sql} AS DOUBLE) AS f FROM "
                 f"{f_input(side)}) WHERE f IS NULL OR isnan(f) LIMIT 1")
        try:
            row = run_bounded(con, lambda q=check: con.execute(q).fetchone(),
                              what=f"indicator {shown(f)}")
        except duckdb.Error as e:
            raise InvalidData(f"indicator {shown(f)} failed: {str(e).splitlines()[0]}") from None
        if row is not None:
            which = "base" if side == "base_episodes" else "new"
            raise InvalidData(f"indicator {f!r} is NULL or NaN for {which} episode {row[0]}")


def _counts(chosen: pa.Table) -> dict[str, int]:
    side = chosen.column("side").to_numpy()
    covered = chosen.column("base_in_cell").to_numpy() > 0
    return {
        "kept": int((side == 0).sum()),
        "replaced": int(((side == 1) & covered).sum()),
        "added": int(((side == 1) & ~covered).sum()),
    }
