"""The SQL sandbox: user queries and indicator expressions read the store's versions, nothing else.

Two layers, so that one mistake in either does not open the store:

1. Before anything runs, the text is parsed by DuckDB and refused unless it is exactly one
   ``SELECT`` statement (no ``COPY … TO``, ``ATTACH``, ``INSTALL``, ``SET``, ``PRAGMA``, ``CALL``,
   and no second statement smuggled in after a ``;``).
2. The connection that runs it has external access switched off except for the store's own
   ``segments/`` and ``versions/`` folders, and its configuration locked, so a table function such
   as ``read_csv('/etc/passwd')`` or a write is refused by DuckDB itself.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import duckdb

from irpo_data.base.errors import InvalidData, QueryLimitExceeded, SqlRefused

T = TypeVar("T")


@dataclass(frozen=True)
class QueryLimits:
    """Bounds on one query or indicator: wall-clock time and DuckDB's memory."""

    timeout_s: float = 60.0
    """Seconds before the query is stopped (``sql --timeout``)."""
    memory_limit: str = "2GB"
    """DuckDB's ``memory_limit`` (``sql --memory-limit``); nothing spills to disk."""

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise InvalidData(f"the query timeout must be > 0 seconds, got {self.timeout_s}")


DEFAULT_LIMITS = QueryLimits()


def check_query(sql: str) -> None:
    """Refuse anything but one SELECT statement, in one line naming what was found."""
    try:
        statements = duckdb.extract_statements(sql)
    except duckdb.Error as e:
        raise SqlRefused(f"SQL does not parse: {_first_line(e)}") from None
    if len(statements) != 1:
        raise SqlRefused(f"one SELECT statement expected, found {len(statements)} statements")
    statement = statements[0]
    if statement.type == duckdb.StatementType.MULTI and "PIVOT" in statement.query.upper():
        raise SqlRefused("a PIVOT without an IN list runs statements of its own to find its "
                         "columns; name them: PIVOT … ON col IN ('a', 'b') USING …")
    if statement.type != duckdb.StatementType.SELECT:
        words = statement.query.split()
        name = words[0].upper() if words else str(statement.type).rsplit(".", 1)[-1]
        raise SqlRefused(f"only SELECT queries may run; refused a {name} statement")


def check_expression(expr: str) -> None:
    """Refuse an indicator expression that is not one scalar expression in a SELECT."""
    check_query(f"SELECT ({expr}) AS f FROM episodes")


def sql_path(path: str | Path) -> str:
    """A file's resolved path as a DuckDB string literal (``'…'``, quotes doubled)."""
    return "'" + str(Path(path).resolve()).replace("'", "''") + "'"


def lock_down(con: duckdb.DuckDBPyConnection, readable: Iterable[Path],
              limits: QueryLimits = DEFAULT_LIMITS) -> None:
    """Allow reads under ``readable`` only, bound memory, then lock the configuration."""
    dirs = ", ".join("'" + str(Path(p).resolve()).replace("'", "''") + "/'" for p in readable)
    # DuckDB adds its temp_directory (./.tmp by default) to the allowed ones: switch it off
    con.execute("SET temp_directory = ''")
    memory = limits.memory_limit.replace("'", "''")
    try:
        con.execute(f"SET memory_limit = '{memory}'")
    except duckdb.Error:
        raise InvalidData(f"--memory-limit takes a size such as 512MB or 2GB, not "
                          f"{limits.memory_limit!r}") from None
    con.execute(f"SET allowed_directories = [{dirs}]")
    con.execute("SET enable_external_access = false")
    con.execute("SET lock_configuration = true")


def run_sandboxed(con: duckdb.DuckDBPyConnection, sql: str,
                  limits: QueryLimits = DEFAULT_LIMITS):  # -> pyarrow.Table
    check_query(sql)
    try:
        return run_bounded(con, lambda: _fetch_bounded(con, sql, limits), limits)
    except duckdb.PermissionException as e:
        raise SqlRefused(f"refused by the sandbox: {_first_line(e)}") from None
    except duckdb.Error as e:
        raise SqlRefused(f"SQL error: {_first_line(e)}") from None


FETCH_ROWS = 65_536
"""Rows per batch in which a query's result is fetched."""


def _fetch_bounded(con: duckdb.DuckDBPyConnection, sql: str, limits: QueryLimits):
    """The result of ``sql`` as an Arrow table, fetched batch by batch from DuckDB's stream.

    The result is what the command then holds and writes, so it is bounded by the same memory
    limit, counted as it arrives: the query stops at the first batch past the limit, and the
    process never holds more than the limit and one batch (a whole result, then checked,
    could be many times the limit)."""
    import pyarrow as pa

    limit = memory_bytes(limits.memory_limit)
    reader = con.sql(sql).to_arrow_reader(FETCH_ROWS)
    batches, held, rows = [], 0, 0
    try:
        for batch in reader:
            held, rows = held + batch.nbytes, rows + batch.num_rows
            if limit is not None and held > limit:
                raise QueryLimitExceeded(
                    f"the query's result holds {held / 1e6:,.0f} MB after {rows:,} rows, more "
                    f"than its memory limit of {limits.memory_limit}; it was stopped there "
                    "(raise --memory-limit, or select fewer rows or columns)")
            batches.append(batch)
        return pa.Table.from_batches(batches, reader.schema)
    finally:
        reader.close()


@dataclass(frozen=True)
class Preview:
    """The first rows of a query's result as Python values, and how many rows it has in all."""

    columns: list[str]
    rows: list[dict[str, object]]
    total: int


PREVIEW_TABLE = "irpo_result"
# types whose values Python may not hold (DuckDB's infinite dates, its unions): shown as text
_AS_TEXT = ("DATE", "TIME", "TIMESTAMP", "INTERVAL", "UNION", "DECIMAL")


def run_preview(con: duckdb.DuckDBPyConnection, sql: str, rows: int,
                limits: QueryLimits = DEFAULT_LIMITS) -> Preview:
    """``sql`` (one SELECT, checked as by :func:`run_sandboxed`) kept inside DuckDB, of which
    the first ``rows`` rows come back as Python values: what a terminal table shows, without
    Arrow. The result is bounded by the memory limit, as DuckDB holds it."""
    check_query(sql)

    def work() -> Preview:
        result = con.sql(sql)
        columns, types = result.columns, [str(t).upper() for t in result.types]
        result.create(PREVIEW_TABLE)
        shown = ", ".join(
            f"CAST({quoted(c)} AS VARCHAR) AS {quoted(c)}" if t.startswith(_AS_TEXT)
            else quoted(c) for c, t in zip(columns, types, strict=True))
        head = con.execute(f"SELECT {shown} FROM {PREVIEW_TABLE} LIMIT {int(rows)}").fetchall()
        (total,) = con.execute(f"SELECT count(*) FROM {PREVIEW_TABLE}").fetchone()
        con.execute(f"DROP TABLE {PREVIEW_TABLE}")
        return Preview(list(columns), [dict(zip(columns, r, strict=True)) for r in head],
                       int(total))

    try:
        return run_bounded(con, work, limits)
    except duckdb.PermissionException as e:
        raise SqlRefused(f"refused by the sandbox: {_first_line(e)}") from None
    except duckdb.Error as e:
        raise SqlRefused(f"SQL error: {_first_line(e)}") from None


def quoted(name: str) -> str:
    """A name as a DuckDB identifier (``"…"``, quotes doubled)."""
    return '"' + name.replace('"', '""') + '"'


def memory_bytes(text: str) -> int | None:
    """``2GB``, ``512 MiB``, ``100MB`` … in bytes (None when DuckDB's own words, such as a
    percentage, give no number of bytes)."""
    import re

    m = re.fullmatch(r"\s*([0-9.]+)\s*([KMGT]?I?B|B)?\s*", str(text).upper())
    if not m:
        return None
    units = {"B": 1, "KB": 1e3, "MB": 1e6, "GB": 1e9, "TB": 1e12,
             "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}
    return int(float(m.group(1)) * units.get(m.group(2) or "B", 1))


def run_bounded(con: duckdb.DuckDBPyConnection, work: Callable[[], T],
                limits: QueryLimits | None = None, what: str = "the query") -> T:
    """``work()`` (DuckDB calls on ``con``) in a thread of its own, interrupted at the time
    limit or at Ctrl-C.

    DuckDB does not return to Python while it executes, so a Ctrl-C in this thread would wait
    for the query to end; here this thread waits in short joins, and a KeyboardInterrupt or
    the deadline calls ``con.interrupt()``, which stops the query within a fraction of a
    second. The memory limit was set by :func:`lock_down`; both limits end in one line."""
    limits = limits or DEFAULT_LIMITS
    outcome: dict[str, object] = {}
    done = threading.Event()  # not Thread.join: a Ctrl-C inside join() can leave it broken

    def target() -> None:
        try:
            outcome["value"] = work()
        except BaseException as e:  # handed to the caller's thread below
            outcome["error"] = e
        finally:
            done.set()

    deadline = time.monotonic() + limits.timeout_s
    threading.Thread(target=target, name="irpo-sql", daemon=True).start()
    try:
        while not done.wait(0.05):
            if time.monotonic() > deadline and "late" not in outcome:
                outcome["late"] = True
                con.interrupt()
    except KeyboardInterrupt:
        con.interrupt()
        done.wait(5)
        raise
    error = outcome.get("error")
    if isinstance(error, duckdb.InterruptException) and outcome.get("late"):
        raise QueryLimitExceeded(f"{what} was stopped at its time limit of "
                                 f"{limits.timeout_s:g} s (--timeout)") from None
    if isinstance(error, duckdb.OutOfMemoryException):
        raise QueryLimitExceeded(f"{what} needed more than its memory limit of "
                                 f"{limits.memory_limit} (--memory-limit)") from None
    if isinstance(error, BaseException):
        raise error
    return outcome["value"]  # type: ignore[return-value]


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
