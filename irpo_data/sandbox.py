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

from collections.abc import Iterable
from pathlib import Path

import duckdb

from irpo_data.errors import SqlRefused


def check_query(sql: str) -> None:
    """Refuse anything but one SELECT statement, in one line naming what was found."""
    try:
        statements = duckdb.extract_statements(sql)
    except duckdb.Error as e:
        raise SqlRefused(f"SQL does not parse: {_first_line(e)}") from None
    if len(statements) != 1:
        raise SqlRefused(f"one SELECT statement expected, found {len(statements)} statements")
    statement = statements[0]
    if statement.type != duckdb.StatementType.SELECT:
        words = statement.query.split()
        name = words[0].upper() if words else str(statement.type).rsplit(".", 1)[-1]
        raise SqlRefused(f"only SELECT queries may run; refused a {name} statement")


def check_expression(expr: str) -> None:
    """Refuse an indicator expression that is not one scalar expression in a SELECT."""
    check_query(f"SELECT ({expr}) AS f FROM episodes")


def lock_down(con: duckdb.DuckDBPyConnection, readable: Iterable[Path]) -> None:
    """Allow reads under ``readable`` only, then lock the connection's configuration."""
    dirs = ", ".join("'" + str(Path(p).resolve()).replace("'", "''") + "/'" for p in readable)
    # DuckDB adds its temp_directory (./.tmp by default) to the allowed ones: switch it off
    con.execute("SET temp_directory = ''")
    con.execute(f"SET allowed_directories = [{dirs}]")
    con.execute("SET enable_external_access = false")
    con.execute("SET lock_configuration = true")


def run_sandboxed(con: duckdb.DuckDBPyConnection, sql: str):  # -> pyarrow.Table
    check_query(sql)
    try:
        return con.sql(sql).to_arrow_table()
    except duckdb.PermissionException as e:
        raise SqlRefused(f"refused by the sandbox: {_first_line(e)}") from None
    except duckdb.Error as e:
        raise SqlRefused(f"SQL error: {_first_line(e)}") from None


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
