"""filter: a subset of a version's episodes as a new version, over the same segments.

``σ_P(D) = {τ ∈ D : P(τ)}``, where the predicate ``P`` is a DuckDB boolean expression over the
version's episodes table, written as in ``sql`` (``success AND length < 40``, ``goal_key IN
(1, 2)``, ``"return" > -30``), optionally ordered (``order_by``) and cut to the first ``limit``
episodes. The episodes keep the version's order unless ``order_by`` is given. The predicate runs
in the query sandbox (it reads the version's episodes table and nothing else) within the query
limits. No step data is copied: the new version points at the same segments, with ``op =
filter``, the predicate in its lineage and the version as its parent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import duckdb
import numpy as np

from irpo_data.base.errors import InvalidData, SqlRefused
from irpo_data.base.sandbox import (
    DEFAULT_LIMITS,
    QueryLimits,
    check_query,
    lock_down,
    run_apart,
    run_bounded,
    shown,
    sql_path,
)

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

MAX_LIMIT = 2**62


def filter_version(store: StoreCore, version: str | Version, where: str, *,
                   order_by: str | None = None, limit: int | None = None,
                   name: str | None = None, limits: QueryLimits = DEFAULT_LIMITS) -> Version:
    """The episodes of ``version`` for which ``where`` holds, as a new version (``σ_where``)."""
    v = store.get(version)
    store.check_new_name(name)
    ords = matching_rows(v, where, order_by=order_by, limit=limit, limits=limits)
    total = len(v)
    if ords.size == 0:
        raise InvalidData(f"no episode of {v.label} matches {where!r}; nothing was written")
    if ords.size == total and np.array_equal(ords, np.arange(total)):
        raise InvalidData(f"every episode of {v.label} matches {where!r}, in its order: the "
                          "filter would repeat the version; nothing was written")
    episodes = v.episodes().take(ords)
    params = {"where": where, "order_by": order_by, "limit": limit, "source": v.id,
              "kept": int(ords.size), "of": total}
    return store.commit(episodes, spec=v.spec, task=v.task, op="filter", params=params,
                        parents=[v.id], name=name)


def matching_rows(v: Version, where: str, *, order_by: str | None = None,
                  limit: int | None = None, limits: QueryLimits = DEFAULT_LIMITS) -> np.ndarray:
    """The rows (positions in ``v``'s episodes table) that the filter keeps, in its order.

    Parsing, planning and running the predicate happen in a process of their own, within
    ``limits`` (:func:`~irpo_data.base.sandbox.run_apart`): DuckDB's optimizer does not heed
    an interrupt, and a long predicate keeps it busy for minutes."""
    path = v.episodes_file()  # checked against its checksum
    what = f"the filter {shown(where)}"

    def job(_warn) -> np.ndarray:
        query = _query(where, order_by, limit)
        con = duckdb.connect(":memory:")
        try:
            con.execute("CREATE VIEW episodes AS SELECT * EXCLUDE (file_row_number), "
                        f"file_row_number AS __row FROM read_parquet({sql_path(path)}, "
                        "file_row_number = true)")
            lock_down(con, readable=[path.parent], limits=limits)
            try:
                rows = run_bounded(con, lambda: con.execute(query).fetchnumpy()["__row"],
                                   limits, what=what)
            except duckdb.PermissionException as e:
                raise SqlRefused(f"refused by the sandbox: {str(e).splitlines()[0]}") from None
            except duckdb.Error as e:
                raise SqlRefused(f"{what} failed: {str(e).splitlines()[0]}") from None
        finally:
            con.close()
        return np.asarray(rows, dtype=np.int64)

    return run_apart(job, limits, what=what)


def _query(where: str, order_by: str | None, limit: int | None) -> str:
    """The one SELECT the filter runs; each part checked alone, so that no part closes another
    (``where = "true) UNION SELECT …"`` is refused)."""
    if not isinstance(where, str) or not where.strip():
        raise InvalidData("--where takes a predicate over the episodes, such as "
                          "\"success AND length < 40\"")
    check_query(f"SELECT 1 FROM episodes WHERE ({where}\n)")
    order = "__row"
    if order_by is not None:
        if not order_by.strip():
            raise InvalidData("--order-by takes an expression, such as \"length DESC\"")
        check_query(f"SELECT 1 FROM episodes ORDER BY {order_by}\n")
        order = f"{order_by}\n, __row"
    # each part on lines of its own: a comment in one ends with its line, not the query
    query = f"SELECT __row FROM episodes WHERE ({where}\n) ORDER BY {order}"
    if limit is not None:
        if not isinstance(limit, int) or not 1 <= limit <= MAX_LIMIT:
            raise InvalidData(f"--limit must be between 1 and {MAX_LIMIT}, got {limit}")
        query += f" LIMIT {limit}"
    check_query(query)
    return query
