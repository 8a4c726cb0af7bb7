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

import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import duckdb

from irpo_data.base.errors import InvalidData, QueryLimitExceeded, SqlRefused
from irpo_data.base.interrupts import raise_if_interrupted

T = TypeVar("T")
Warn = Callable[[str], None]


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
            raise_if_interrupted()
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


GRACE_S = 1.0
"""How long past its time limit a query's process may take to stop itself (an interrupt from
:func:`run_bounded`, with its own line) before it is killed."""

WAKE_S = 0.25
"""How often a wait for a query looks for a Ctrl-C that Python dropped
(:func:`irpo_data.base.interrupts.raise_if_interrupted`)."""

_FRAME = struct.Struct("!cQ")  # kind, payload length
_child_fd: int | None = None  # in a process of run_apart: where its frames go


def run_apart(job: Callable[[Warn], T], limits: QueryLimits | None = None,
              what: str = "the query", warn: Warn | None = None) -> T:
    """``job(warn)`` in a process of its own, killed at the time limit or at Ctrl-C.

    DuckDB heeds ``con.interrupt()`` only while it executes: its parser and optimizer do not
    look, and a predicate of 100 KB keeps the optimizer busy for minutes (a thread could only be
    left running). The work therefore runs in a forked child: the child builds its connection,
    parses, plans and executes, and sends back its result (or its error, an
    :class:`~irpo_data.base.errors.IrpoError` as raised there) and every line it ``warn``-s;
    the parent waits, and kills it at ``limits.timeout_s`` (plus :data:`GRACE_S`) counted from
    the fork or from the child's :func:`clock_starts` (work before it, such as checking a
    store's files, is not the query's), or at once on Ctrl-C, whose KeyboardInterrupt it then
    raises. ``job``'s result must pickle. Where ``os.fork`` is missing, ``job`` runs here."""
    limits = limits or DEFAULT_LIMITS
    warn = warn or (lambda line: None)
    if not hasattr(os, "fork") or _child_fd is not None:
        return job(warn)
    for stream in (sys.stdout, sys.stderr):  # what the child inherits unflushed, it would repeat
        stream.flush()
    read_fd, write_fd = os.pipe()
    # a Ctrl-C is held from before the fork until the child is known, so that none can leave
    # it running unseen (holding the command's stdout and stderr open)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        with warnings.catch_warnings():  # Python 3.12 warns of fork in a threaded process:
            warnings.simplefilter("ignore", DeprecationWarning)  # the child runs only this job
            pid = os.fork()
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        raise
    if pid == 0:  # pragma: no cover (the child; coverage does not follow it)
        _child(job, read_fd, write_fd, mask)
    child = _Child(pid)
    try:
        os.close(write_fd)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a Ctrl-C held is raised here
        return _await_child(child, read_fd, limits, what, warn)
    finally:  # done, failed, past its limit or Ctrl-C: the child is gone when this returns
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # a second Ctrl-C
        try:  # waits until the child is killed and reaped
            os.close(read_fd)
            child.end()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)


def clock_starts() -> None:
    """In a process of :func:`run_apart`: the query's time limit starts now."""
    if _child_fd is not None:
        _send(_child_fd, b"R", b"")


def _child(job: Callable[[Warn], T], read_fd: int, write_fd: int,
           mask: Iterable[signal.Signals]) -> None:  # pragma: no cover
    global _child_fd
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent answers Ctrl-C and kills it
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        os.close(read_fd)
        _child_fd = write_fd
        try:
            outcome: tuple[str, object] = ("value", job(lambda line: _send(
                write_fd, b"W", str(line).encode("utf-8", "replace"))))
        except BaseException as e:  # handed to the parent, which raises it
            outcome = ("error", e)
        try:
            data = pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as e:  # an error that does not pickle: its type and line
            error = outcome[1] if outcome[0] == "error" else e
            data = pickle.dumps(("error", RuntimeError(f"{type(error).__name__}: {error}")))
        _send(write_fd, b"D", data)
    finally:
        os._exit(0)


def _send(fd: int, kind: bytes, payload: bytes) -> None:
    view = memoryview(_FRAME.pack(kind, len(payload)) + payload)
    while view:
        view = view[os.write(fd, view):]


class _Child:
    """A forked child of :func:`run_apart`, reaped exactly once."""

    def __init__(self, pid: int) -> None:
        self.pid, self.status = pid, None

    def end(self) -> None:
        """Kill the child if it still runs, and reap it."""
        if self.status is None:
            os.kill(self.pid, signal.SIGKILL)
            self.wait()

    def wait(self) -> str:
        """Reap the child; how it ended, in words."""
        if self.status is None:
            self.status = os.waitpid(self.pid, 0)[1]
        if os.WIFSIGNALED(self.status):
            return f"its process was killed by signal {os.WTERMSIG(self.status)}"
        return f"its process exited with status {os.waitstatus_to_exitcode(self.status)}"


def _await_child(child: _Child, fd: int, limits: QueryLimits, what: str, warn: Warn):
    """Read the child's frames until its result, within the time limit (Ctrl-C and the limit
    leave the killing to the caller)."""
    buf = bytearray()
    deadline = time.monotonic() + limits.timeout_s + GRACE_S
    receiving = False  # the result is on its way: the work is done, the limit no longer applies
    while True:
        while len(buf) >= _FRAME.size:
            kind, size = _FRAME.unpack_from(buf)
            if len(buf) < _FRAME.size + size:
                receiving = kind == b"D"
                break
            payload = bytes(buf[_FRAME.size:_FRAME.size + size])
            del buf[:_FRAME.size + size]
            if kind == b"W":
                warn(payload.decode("utf-8", "replace"))
            elif kind == b"R":
                deadline = time.monotonic() + limits.timeout_s + GRACE_S
            elif kind == b"D":
                status, value = pickle.loads(payload)
                child.wait()
                if status == "error":
                    raise value  # type: ignore[misc]
                return value
        left = deadline - time.monotonic()
        if not receiving and left <= 0:
            raise QueryLimitExceeded(f"{what} was stopped at its time limit of "
                                     f"{limits.timeout_s:g} s (--timeout)")
        raise_if_interrupted()  # a Ctrl-C that Python dropped still ends the wait
        ready, _, _ = select.select([fd], [], [], min(WAKE_S, left) if not receiving else WAKE_S)
        if ready:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                raise QueryLimitExceeded(f"{what} ended without a result ({child.wait()}; "
                                         "out of memory?)")
            buf += chunk


def shown(text: str, width: int = 80) -> str:
    """``text`` (a predicate, an indicator) as an error line names it: quoted, and cut to about
    ``width`` characters with its length told, so that one line stays short."""
    quoted_text = repr(text)
    if len(quoted_text) <= width:
        return quoted_text
    return f"{quoted_text[:width]}… ({len(text):,} characters)"


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
