"""SQL over the store: a DuckDB connection with one schema per version name.

``v3.episodes`` and ``v3.steps`` for every name (quote names that are not identifiers:
``"my-run".episodes``), plus ``versions`` (one row per version) and ``lineage`` (child, parent,
op). Queries run in the sandbox of :mod:`irpo_data.sandbox`.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from irpo_data.sandbox import DEFAULT_LIMITS, QueryLimits, lock_down, run_sandboxed

if TYPE_CHECKING:
    from irpo_data.store import Store
    from irpo_data.version import Version


def connect(store: Store, limits: QueryLimits = DEFAULT_LIMITS) -> duckdb.DuckDBPyConnection:
    """A sandboxed connection with every version's views; it reads the store and nothing else."""
    con = duckdb.connect(":memory:")
    versions = store.list_versions()
    for v in versions:
        for name in v.names:
            _create_views(con, store, v, name)
    con.register("versions", _versions_table(versions))
    con.register("lineage", _lineage_table(versions))
    lock_down(con, readable=[store.root / "segments", store.root / "versions"], limits=limits)
    return con


def run_sql(store: Store, query: str, limits: QueryLimits = DEFAULT_LIMITS) -> pa.Table:
    """``query`` (one SELECT) on the store's views, within ``limits`` (time and memory)."""
    con = connect(store, limits)
    try:
        return run_sandboxed(con, query, limits)
    finally:
        con.close()


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _path(p) -> str:
    return "'" + str(p.resolve()).replace("'", "''") + "'"


def _create_views(con: duckdb.DuckDBPyConnection, store: Store, v: Version, name: str) -> None:
    schema = _quote(name)
    con.execute(f"CREATE SCHEMA {schema}")
    con.execute(
        f"CREATE VIEW {schema}.episodes AS SELECT * FROM read_parquet("
        f"{_path(v.folder / 'episodes.parquet')})"
    )
    paths = [store.segment_path(s) for s in v.manifest["segments"]]
    files = "[" + ", ".join(_path(p) for p in paths) + "]"
    if _tiles_its_segments(v, paths):  # every row of its segments, once: no join needed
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


def _tiles_its_segments(v: Version, paths) -> bool:
    """The version's episodes cover each row of its segments exactly once."""
    eps = v.episodes().select(["segment", "row_start"])
    starts = set(zip(eps.column("segment").to_pylist(), eps.column("row_start").to_pylist(),
                     strict=True))
    rows = sum(pq.ParquetFile(p).metadata.num_rows for p in paths)
    return len(starts) == eps.num_rows and rows == v.manifest["steps"]


def _versions_table(versions: list[Version]) -> pa.Table:
    rows = [
        {
            "id": v.id,
            "name": v.name,
            "names": v.names,
            "task": v.task,
            "op": v.manifest["op"]["kind"],
            "params": json.dumps(v.manifest["op"]["params"], sort_keys=True),
            "parents": v.parents,
            "episodes": v.manifest["episodes"],
            "steps": v.manifest["steps"],
            "created": v.manifest.get("created"),
        }
        for v in versions
    ]
    schema = pa.schema([
        ("id", pa.string()), ("name", pa.string()), ("names", pa.list_(pa.string())),
        ("task", pa.string()), ("op", pa.string()), ("params", pa.string()),
        ("parents", pa.list_(pa.string())), ("episodes", pa.int64()), ("steps", pa.int64()),
        ("created", pa.string()),
    ])
    return pa.Table.from_pylist(rows, schema=schema)


def _lineage_table(versions: list[Version]) -> pa.Table:
    rows = [{"child": v.id, "parent": p, "op": v.manifest["op"]["kind"]}
            for v in versions for p in v.parents]
    schema = pa.schema([("child", pa.string()), ("parent", pa.string()), ("op", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)
