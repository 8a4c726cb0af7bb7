"""SQL over the store: a DuckDB connection with one schema per version name.

``v3.episodes`` and ``v3.steps`` for every name (quote names that are not identifiers:
``"my-run".episodes``), plus ``versions`` (one row per version), ``lineage`` (child, parent,
op), ``policies``, ``evals`` (every evaluation), ``runs``, ``names`` (kind, name, id) and
``sources`` (an episode's ``source`` with its producer's name). Queries run in the sandbox of
:mod:`irpo_data.base.sandbox`.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

import duckdb

from irpo_data.base.errors import Corrupted, SqlRefused
from irpo_data.base.sandbox import (
    DEFAULT_LIMITS,
    Preview,
    QueryLimits,
    clock_starts,
    lock_down,
    quoted,
    run_apart,
    run_preview,
    run_sandboxed,
    sql_path,
)
from irpo_data.core import records
from irpo_data.core.records import Rows
from irpo_data.core.refs import RESERVED

if TYPE_CHECKING:
    import pyarrow as pa

    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version


Warn = Callable[[str], None]


def connect(store: StoreCore, limits: QueryLimits = DEFAULT_LIMITS, warn: Warn | None = None
            ) -> tuple[duckdb.DuckDBPyConnection, dict[str, str]]:
    """A sandboxed connection with a schema per name of every readable version, whose files are
    checked against their checksums first; it reads the store and nothing else. Returns it with
    the names left out (a damaged version, a name DuckDB cannot take) and why, each also told
    to ``warn``."""
    warn = warn or _warn
    con = duckdb.connect(":memory:")
    versions, broken = store.scan_versions()
    skipped = {n: b.problem for b in broken for n in b.names}
    skipped.update({n: f"refs/{n} is damaged ({why})"
                    for n, why in store.version_refs.scan().damaged.items()})
    readable = []
    for v in versions:
        try:
            v.check_files()
            tiles = _tiles_its_segments(con, store, v)
        except Corrupted as e:
            skipped.update({n: str(e) for n in v.names})
            continue
        readable.append(v)
        for name in v.names:
            why = _schema_clash(con, name)
            if why:
                skipped[name] = why
            else:
                _create_views(con, store, v, name, tiles)
    for name, why in skipped.items():
        warn(f"{name} is left out of sql: {why}")
    load_rows(con, "versions", _versions_table(readable))
    load_rows(con, "lineage", _lineage_table(readable))
    for name, table in records.provenance_tables(store, warn).items():
        load_rows(con, name, table)
    lock_down(con, readable=[store.root / "segments", store.root / "versions"], limits=limits)
    return con, skipped


def run_sql(store: StoreCore, query: str, limits: QueryLimits = DEFAULT_LIMITS,
            warn: Warn | None = None) -> pa.Table:
    """``query`` (one SELECT) on the store's views, within ``limits`` (time and memory). A query
    that needs a version left out (damaged) fails naming it."""
    return _run(store, query, limits, warn, lambda con: run_sandboxed(con, query, limits))


def preview_sql(store: StoreCore, query: str, rows: int, limits: QueryLimits = DEFAULT_LIMITS,
                warn: Warn | None = None) -> Preview:
    """As :func:`run_sql`, but only the first ``rows`` rows come back, as Python values, with
    the result's row count: a terminal's table, with no Arrow (nor pyarrow's start-up)."""
    return _run(store, query, limits, warn, lambda con: run_preview(con, query, rows, limits))


def _run(store: StoreCore, query: str, limits: QueryLimits, warn: Warn | None, work):
    """``work(con)`` on a connection to the store, in a process of its own
    (:func:`~irpo_data.base.sandbox.run_apart`): parsing and planning, which DuckDB does not
    interrupt, are bounded by the time limit as its execution is. The clock starts once the
    store's files are checked and its views made."""

    def job(child_warn: Warn):
        con, skipped = connect(store, limits, child_warn)
        clock_starts()
        try:
            return work(con)
        except SqlRefused as e:
            for name, why in skipped.items():
                if f"{name}.".lower() in query.lower() or f'"{name}"'.lower() in query.lower():
                    raise Corrupted(f"{name} cannot be queried: {why}") from None
            raise SqlRefused(str(e) + _quoting_hint(query, store.refs())) from None
        finally:
            con.close()

    return run_apart(job, limits, warn=warn or _warn)


def _quoting_hint(query: str, names: dict[str, str]) -> str:
    """A hint for a name used unquoted that SQL reads as arithmetic (``run-1-D0.episodes``)."""
    for name in sorted(names, key=len, reverse=True):
        if any(c in name for c in "-.") and f"{name}." in query and f'"{name}".' not in query:
            return f'; names with "-" or "." are quoted in SQL: "{name}".episodes'
    return ""


def _warn(line: str) -> None:
    warnings.warn(line, stacklevel=3)


def _schema_clash(con: duckdb.DuckDBPyConnection, name: str) -> str | None:
    """Why ``name`` cannot be a schema here (a reserved name, or one that differs only in case
    from a schema made already: DuckDB's names are case-insensitive), else None."""
    if name.lower() in RESERVED:
        return "a name DuckDB reserves; `irpo-data untag` it and tag the version anew"
    taken = con.execute("SELECT schema_name FROM information_schema.schemata").fetchall()
    other = next((s for (s,) in taken if s.lower() == name.lower()), None)
    if other is not None:
        return f"differs only in case from the name {other!r}; `irpo-data untag` one of them"
    return None


def _create_views(con: duckdb.DuckDBPyConnection, store: StoreCore, v: Version, name: str,
                  tiles: bool) -> None:
    """Schema ``name`` with its ``episodes`` and ``steps`` views; ``tiles``: the episodes cover
    each row of their segments once, so ``steps`` reads the segments without a join."""
    schema = quoted(name)
    con.execute(f"CREATE SCHEMA {schema}")
    con.execute(
        f"CREATE VIEW {schema}.episodes AS SELECT * FROM read_parquet("
        f"{sql_path(v.folder / 'episodes.parquet')})"
    )
    paths = [store.segment_path(s) for s in v.manifest["segments"]]
    files = "[" + ", ".join(sql_path(p) for p in paths) + "]"
    if tiles:
        con.execute(f"CREATE VIEW {schema}.steps AS SELECT * FROM read_parquet({files})")
        return
    seg_dir = str((store.root / "segments").resolve()).replace("'", "''")
    con.execute(
        f"""CREATE VIEW {schema}.steps AS
        SELECT s.* EXCLUDE (filename, file_row_number)
        FROM read_parquet({files}, filename = true, file_row_number = true) s
        JOIN (SELECT '{seg_dir}/' || segment || '.parquet' AS filename, row_start, length
              FROM {schema}.episodes) e
          ON s.filename = e.filename
         AND s.file_row_number >= e.row_start
         AND s.file_row_number < e.row_start + e.length"""
    )


def _tiles_its_segments(con: duckdb.DuckDBPyConnection, store: StoreCore, v: Version
                        ) -> bool:
    """Whether the version's episodes cover each row of its segments exactly once, from one
    read of its episodes file by DuckDB and the segments' row counts. Raises
    :class:`Corrupted` if the file names a segment its manifest does not
    (:meth:`Version.episodes` then names file and versions)."""
    episodes = sql_path(v.folder / "episodes.parquet")
    n, starts, named = con.execute(
        f"SELECT count(*), count(DISTINCT (segment, row_start)), list(DISTINCT segment) "
        f"FROM read_parquet({episodes})").fetchone()
    if not set(named or []) <= set(v.manifest["segments"]):
        v.episodes()
        raise Corrupted(f"{v.label}: its episodes name segments its manifest does not")
    files = ", ".join(sql_path(store.segment_path(s)) for s in v.manifest["segments"])
    (rows,) = con.execute(
        f"SELECT coalesce(sum(num_rows), 0) FROM parquet_file_metadata([{files}])").fetchone()
    return starts == n and rows == v.manifest["steps"]


ROWS_BOUND = 2000  # load_rows binds up to this many rows as structs, more through Arrow


def load_rows(con: duckdb.DuckDBPyConnection, name: str, table: Rows) -> None:
    """``table`` as the DuckDB table ``name``, of its columns' types: bound as one list of
    structs when small (no Arrow), through Arrow when large (binding is slow per row)."""
    columns = ", ".join(f'"{c}" {t}' for c, t in table.columns)
    if len(table.rows) <= ROWS_BOUND:
        con.execute(f"CREATE TABLE {name} AS SELECT r.* FROM "
                    f"(SELECT unnest($1::STRUCT({columns})[]) AS r)", [table.rows])
        return
    import pyarrow as pa

    con.execute(f"CREATE TABLE {name} ({columns})")
    source = pa.Table.from_pylist(table.rows)
    con.register("irpo_rows", source)
    con.execute(f"INSERT INTO {name} BY NAME SELECT * FROM irpo_rows")
    con.unregister("irpo_rows")


def _versions_table(versions: list[Version]) -> Rows:
    rows = [
        {
            "id": v.id,
            "name": v.name,
            "names": list(v.names),
            "task": v.task,
            "op": v.manifest["op"]["kind"],
            "params": json.dumps(v.manifest["op"]["params"], sort_keys=True),
            "parents": list(v.parents),
            "episodes": v.manifest["episodes"],
            "steps": v.manifest["steps"],
            "created": v.manifest.get("created"),
        }
        for v in versions
    ]
    return Rows((("id", "VARCHAR"), ("name", "VARCHAR"), ("names", "VARCHAR[]"),
                 ("task", "VARCHAR"), ("op", "VARCHAR"), ("params", "VARCHAR"),
                 ("parents", "VARCHAR[]"), ("episodes", "BIGINT"), ("steps", "BIGINT"),
                 ("created", "VARCHAR")), rows)


def _lineage_table(versions: list[Version]) -> Rows:
    rows = [{"child": v.id, "parent": p, "op": v.manifest["op"]["kind"]}
            for v in versions for p in v.parents]
    return Rows((("child", "VARCHAR"), ("parent", "VARCHAR"), ("op", "VARCHAR")), rows)
