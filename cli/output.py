"""The one output layer of the CLI: results on stdout, everything else on stderr.

* ``table``: rich, with markup off and control characters shown escaped (``\\x1b``), so data
  prints literally; cells wrap, never cut; off a terminal no width limit applies. Long results
  show their first :data:`TABLE_ROWS` rows and say how many more there are.
* ``csv`` and ``json``: written by DuckDB from the Arrow result, in batches, at full precision,
  ``\\n`` line ends. JSON is one document (an array of rows, or one object for a record).
* ``parquet``: written by pyarrow to ``--out FILE``.

Progress, notices and warnings go to stderr (:data:`err_console`, :func:`open_bar`): on a
terminal a bar, elsewhere one line every :data:`LINE_EVERY_S` seconds (``IRPO_PROGRESS_EVERY``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
import time
from contextlib import closing
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from irpo_data.base.interrupts import raise_if_interrupted

if TYPE_CHECKING:
    import pyarrow as pa

    from irpo_data.base.sandbox import Preview

TABLE_ROWS = 50
LINE_EVERY_S = 5.0  # IRPO_PROGRESS_EVERY overrides it

console = Console(markup=False, highlight=False, emoji=False,
                  width=None if sys.stdout.isatty() else 1_000_000)


def silence_stdout() -> None:
    """stdout's reader went away (``… | head``): point stdout at /dev/null, so that no later
    write or the exit's flush fails again."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def _reader_left() -> None:
    """stdout's reader went away: stop quietly with success, as ``cat`` does, instead of rich's
    silent exit 1."""
    silence_stdout()
    raise SystemExit(0)


console.on_broken_pipe = _reader_left  # type: ignore[method-assign]
err_console = Console(stderr=True, markup=False, highlight=False, emoji=False, soft_wrap=True)


class Format(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"
    parquet = "parquet"


ALL = (Format.table, Format.csv, Format.json, Format.parquet)


def format_option(*formats: Format):
    """The ``--format`` option of a command that honours exactly ``formats`` (its own choices,
    so ``--help`` lists only those)."""
    names = [f.value for f in formats]
    choices = StrEnum("Formats_" + "_".join(names), {n: n for n in names})
    more = " (parquet needs --out FILE)" if Format.parquet in formats else ""
    return Annotated[choices, typer.Option("--format", case_sensitive=False,
                                           help=f"Output format{more}.")]


OutOpt = Annotated[Path | None, typer.Option(
    "--out", help="Write the result to FILE instead of stdout, whole or not at all (a symlink "
    "there, or a path inside a store, is refused).", show_default=False)]


def short(vid: str | None) -> str:
    return vid[:12] if vid else ""


def printable(value: Any) -> str:
    """``value`` as text with control characters escaped, so that a terminal shows them."""
    text = _plain(value)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _plain(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_plain(x) for x in value) + "]"
    if isinstance(value, dict):
        return json.dumps(value, default=str)
    return str(value)


class _Table(Table):
    """A rich table that, off a terminal (piped, or into ``--out``), where no width limit
    applies, draws no outer frame and pads no line past its content: one long cell (a manifest
    in ``show``) would otherwise pad every row, and the frame's rules, to its width."""

    def __rich_console__(self, console, options):
        from rich.segment import Segment

        if console.is_terminal:
            yield from super().__rich_console__(console, options)
            return
        self.show_edge, self.title_justify = False, "left"
        for line in Segment.split_lines(super().__rich_console__(console, options)):
            while line and not line[-1].text.rstrip():
                line.pop()
            if line:
                last = line[-1]
                line[-1] = Segment(last.text.rstrip(), last.style, last.control)
            yield from line
            yield Segment.line()


def rows_table(rows: list[dict[str, Any]], title: str | None = None,
               columns: list[str] | None = None) -> Table:
    """A rich table of ``rows``: every cell literal text, wrapped rather than cut; its
    ``columns`` (default: the first row's keys) are shown even when there are no rows."""
    table = _Table(title=printable(title) if title else None)
    columns = columns if columns is not None else list(rows[0]) if rows else []
    for c in columns:
        table.add_column(Text(printable(c)), overflow="fold")
    for r in rows:
        table.add_row(*(Text(printable(r.get(c))) for c in columns))
    return table


def emit_table(table: pa.Table, fmt: str, out: Path | None = None,
               title: str | None = None) -> None:
    """A result table in ``fmt``, on stdout or into ``out``."""
    fmt = Format(fmt)
    if fmt is Format.parquet:
        import pyarrow.parquet as pq

        if out is None:
            from irpo_data.base.errors import InvalidData

            raise InvalidData("--format parquet needs --out FILE (Parquet is not written to a "
                              "terminal)")
        table = _as_text(table, _parquet_cannot_hold, "Parquet cannot hold")
        # row groups of 65,536 rows: the writer encodes one at a time, not the whole result
        _atomic(out, lambda path: pq.write_table(table, path, row_group_size=1 << 16))
        wrote(out, table.num_rows)
    elif fmt is Format.table:
        shown = _as_text(table.slice(0, TABLE_ROWS), _python_cannot_show, None)
        _print_shown(rows_table(shown.to_pylist(), title), table.num_rows, out)
    else:
        _duckdb_write(table, fmt, out)


def _print_shown(rendered: Table, total: int, out: Path | None) -> None:
    """A rendered table of the first :data:`TABLE_ROWS` of ``total`` rows, to stdout or ``out``,
    with a note of the rows left out."""
    _print_to(rendered, out)
    if total > TABLE_ROWS:
        err_console.print(f"… {total - TABLE_ROWS:,} more rows not shown; "
                          "--format csv, json or parquet (with --out FILE) gives them all")
    if out is not None:
        wrote(out, min(total, TABLE_ROWS))


def _print_to(rendered: Table, out: Path | None) -> None:
    """A rendered table on stdout, or written whole into ``out``."""
    if out is None:
        console.print(rendered)
        return

    def write(path: Path) -> None:
        with open(path, "w", encoding="utf-8") as fh:
            Console(file=fh, width=1_000_000, markup=False, highlight=False).print(rendered)

    _atomic(out, write)


def emit_rows(rows: list[dict[str, Any]], fmt: str, out: Path | None = None,
              title: str | None = None) -> None:
    """Python rows in ``fmt``; a table is drawn from them directly (no Arrow, so ``list`` and
    ``show`` start without loading pyarrow)."""
    if Format(fmt) is Format.table:
        _print_shown(rows_table(rows[:TABLE_ROWS], title), len(rows), out)
        return
    emit_table(_from_rows(rows), fmt, out, title)


def emit_preview(preview: Preview, out: Path | None = None) -> None:
    """A query's first rows as a table (the rows left out counted on stderr)."""
    _print_shown(rows_table(preview.rows, columns=preview.columns), preview.total, out)


def emit_record(record: dict[str, Any], fmt: str, out: Path | None = None,
                title: str | None = None) -> None:
    """One record (stats, diff, eval): a two-column table, a JSON object, or one row."""
    fmt = Format(fmt)
    if fmt is Format.json:
        text = json.dumps(_finite(record), indent=2, default=str, allow_nan=False) + "\n"
        _text_out(text, out)
    elif fmt is Format.table:
        table = _Table(title=printable(title) if title else None, show_header=False)
        table.add_column("key", style="bold")
        table.add_column("value", overflow="fold")
        for k, v in record.items():
            table.add_row(Text(printable(k)), Text(printable(v)))
        _print_to(table, out)
        if out is not None:
            wrote(out, 1)
    else:
        emit_table(_from_rows([{k: _flat(v) for k, v in record.items()}]), fmt, out)


def _flat(v: Any) -> Any:
    return json.dumps(v, default=str) if isinstance(v, dict) else v


def _finite(v: Any) -> Any:
    """NaN and ±inf as null: JSON has no such numbers."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    return v


def _from_rows(rows: list[dict[str, Any]]) -> pa.Table:
    import pyarrow as pa

    if not rows:
        return pa.table({})
    return pa.Table.from_pylist(rows)


def _duckdb_write(table: pa.Table, fmt: Format, out: Path | None) -> None:
    import duckdb

    options = "FORMAT csv, HEADER true" if fmt is Format.csv else "FORMAT json, ARRAY true"
    if table.num_columns == 0:  # DuckDB registers no table without columns
        empty = "" if fmt is Format.csv else "[]\n"
        if out is not None:
            _atomic(out, lambda path: path.write_text(empty))
            wrote(out, 0)
        else:
            sys.stdout.write(empty)
        return
    con = duckdb.connect(":memory:")
    try:
        # one thread: DuckDB's writer then holds a chunk at a time beside the result (each
        # thread of a parallel COPY buffers its own: twice the result again on two cores)
        con.execute("SET threads = 1")
        con.register("source", table)
        select = _json_safe_select(table) if fmt is Format.json else "SELECT * FROM source"
        con.execute(f"CREATE VIEW result AS {select}")

        def write(path: Path) -> None:
            quoted = "'" + str(path).replace("'", "''") + "'"
            try:
                con.execute(f"COPY result TO {quoted} ({options})")
            except duckdb.IOException as e:  # a full disk: the one line of any failed write
                raise _os_error(e) from None

        if out is not None:
            _atomic(out, write)
            wrote(out, table.num_rows)
            return
        try:
            with tempfile.TemporaryDirectory(prefix="irpo-out-") as tmp:
                path = Path(tmp) / f"result.{fmt.value}"
                write(path)
                with open(path, encoding="utf-8") as fh:
                    shutil.copyfileobj(fh, sys.stdout, 1 << 20)
                sys.stdout.flush()
        except BrokenPipeError:  # the reader left (… | head): the app stops quietly
            raise
        except OSError as e:  # its temporary folder's disk is full, say
            from irpo_data.base.errors import InvalidData

            raise InvalidData(f"could not write the result: {e.strerror or e}") from None
    finally:
        con.close()


def _os_error(e: Exception) -> OSError:
    """DuckDB's IOException as the OSError it reports (its errno, where it names one)."""
    import errno
    import re

    found = re.search(r'"errno"\s*:\s*"?(\d+)', str(e))
    if found:
        number = int(found.group(1))
        return OSError(number, os.strerror(number))
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return OSError(errno.EIO, text.removeprefix("IO Error: "))


def _parquet_cannot_hold(kind: pa.DataType) -> bool:
    import pyarrow as pa

    return (pa.types.is_interval(kind) or pa.types.is_union(kind)
            or pa.types.is_dictionary(kind) and pa.types.is_union(kind.value_type))


def _python_cannot_show(kind: pa.DataType) -> bool:
    """Types whose values Python may not hold (DuckDB's infinite dates and timestamps)."""
    import pyarrow as pa

    return (pa.types.is_temporal(kind) or pa.types.is_interval(kind) or pa.types.is_union(kind)
            or pa.types.is_decimal(kind))


def _as_text(table: pa.Table, cannot, what: str | None) -> pa.Table:
    """``table`` with every column whose type ``cannot`` hold written as DuckDB's text of it;
    with ``what``, a note on stderr names each such column."""
    columns = [f.name for f in table.schema if cannot(f.type)]
    if not columns or not table.num_columns:
        return table
    import duckdb
    if what:
        notice(f"note: {what} {', '.join(columns)}; written as text")
    con = duckdb.connect(":memory:")
    try:
        con.register("source", table)
        parts = [f"CAST({_quoted(f.name)} AS VARCHAR) AS {_quoted(f.name)}"
                 if f.name in columns else _quoted(f.name) for f in table.schema]
        return con.sql(f"SELECT {', '.join(parts)} FROM source").to_arrow_table()
    finally:
        con.close()


def _quoted(name: str) -> str:
    """A column name as a DuckDB identifier."""
    return '"' + name.replace('"', '""') + '"'


def _json_safe_select(table: pa.Table) -> str:
    """SELECT of every column with NaN and ±inf as null (JSON has no such numbers), in float
    columns and in lists of floats."""
    import pyarrow as pa

    parts = []
    for field in table.schema:
        name, kind = _quoted(field.name), field.type
        if pa.types.is_floating(kind):
            parts.append(f"CASE WHEN isfinite({name}) THEN {name} END AS {name}")
        elif (pa.types.is_list(kind) or pa.types.is_large_list(kind)
              or pa.types.is_fixed_size_list(kind)) and pa.types.is_floating(kind.value_type):
            parts.append(f"list_transform({name}, lambda x: CASE WHEN isfinite(x) THEN x END) "
                         f"AS {name}")
        else:
            parts.append(name)
    return f"SELECT {', '.join(parts) or '*'} FROM source"


def _text_out(text: str, out: Path | None) -> None:
    if out is None:
        sys.stdout.write(text)
    else:
        _atomic(out, lambda path: path.write_text(text))
        wrote(out, 1)


def _atomic(out: Path, write) -> None:
    """``write(tmp)``, then renamed onto ``out``: never a half-written file, through the one
    writer of every output (:func:`irpo_data.base.outputs.write_file`).

    ``out`` is a regular file or nothing yet: a symlink (never written through), a device,
    FIFO, socket or folder there is refused, and so is a path inside a store. A failed write
    (a full disk, no permission) is one line, with the temporary removed."""
    from irpo_data.base.outputs import write_file

    write_file(Path(out), write, "--out")


def output_target(out: Path) -> Path:
    """The file that ``--out`` names, checked before any work
    (:func:`irpo_data.base.outputs.check_file`), or one clear error."""
    from irpo_data.base.outputs import check_file

    return check_file(Path(out), "--out")


def wrote(path: Path, rows: int) -> None:
    err_console.print(f"wrote {rows:,} row{'s' if rows != 1 else ''} to {path}")


def notice(message: str) -> None:
    err_console.print(message)


# -- progress ---------------------------------------------------------------------------------


class _LineBar:
    """Progress off a terminal: one line every ``LINE_EVERY_S`` seconds, and one at the end."""

    def __init__(self, label: str, total: int | None, unit: str):
        self.label, self.total, self.unit = label, total, unit
        from irpo_data.base.fsutil import env_seconds

        self.every = env_seconds("IRPO_PROGRESS_EVERY", LINE_EVERY_S)
        self.start = self.last = time.monotonic()
        self.done, self.info, self.printed = 0, "", None

    def update(self, completed: int, info: str = "") -> None:
        raise_if_interrupted()
        self.done, self.info = completed, info
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            self._line()

    def _line(self) -> None:
        if self.printed == (self.done, self.info):
            return
        self.printed = (self.done, self.info)
        of = f"/{self.total:,}" if self.total else ""
        elapsed = time.strftime("%H:%M:%S", time.gmtime(time.monotonic() - self.start))
        info = f", {self.info}" if self.info else ""
        err_console.print(f"{self.label}: {self.done:,}{of} {self.unit}{info} [{elapsed}]")

    def close(self) -> None:
        self._line()


class _RichBar:
    def __init__(self, label: str, total: int | None, unit: str):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(
            TextColumn(label.replace("[", "\\[")), BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} " + unit),
            TextColumn("{task.fields[info]}", markup=False), TimeElapsedColumn(),
            console=err_console)
        self.progress.start()
        self.task = self.progress.add_task(label, total=total, info="")

    def update(self, completed: int, info: str = "") -> None:
        raise_if_interrupted()
        self.progress.update(self.task, completed=completed, info=info)

    def close(self) -> None:
        self.progress.stop()


def open_bar(label: str, total: int | None, unit: str):
    """A progress bar on stderr (a line every few seconds where stderr is not a terminal);
    call ``update(completed, info)`` and ``close()``."""
    return (_RichBar if err_console.is_terminal else _LineBar)(label, total, unit)


class _LazyBar:
    """A bar opened at its first update, so that input refused before any work shows none."""

    def __init__(self, label: str, total: int | None, unit: str):
        self.args, self.bar = (label, total, unit), None

    def update(self, completed: int, info: str = "") -> None:
        if self.bar is None:
            self.bar = open_bar(*self.args)
        self.bar.update(completed, info)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def lazy_bar(label: str, total: int | None, unit: str) -> closing[Any]:
    """:func:`bar`, shown from its first update on."""
    return closing(_LazyBar(label, total, unit))


def bar(label: str, total: int | None, unit: str) -> closing[Any]:
    """:func:`open_bar` as a context: closed at its end, whatever ends it."""
    return closing(open_bar(label, total, unit))


FormatOpt = format_option(*ALL)
"""``--format`` of a command that prints rows or a record: every format."""
CreatedFormatOpt = format_option(Format.table, Format.json)
"""``--format`` of a command that prints a line or a table, or one JSON record (one that creates
a version or a policy, say)."""


def count(n: int, unit: str) -> str:
    """``1 episode``, ``2 episodes``."""
    return f"{n} {unit}{'s' * (n != 1)}"


def print_created(version, unit: str = "episode") -> None:
    """The line of a command that made a version, or found its content already stored: its
    name, id and size in ``unit`` (an episode, a flight), and for content already in the
    store the names it has there."""
    size = f"({count(len(version), unit)}, {version.manifest['steps']} steps)"
    if version.reused:
        console.print(f"{version.name} {version.id}  {size}: already in the store as "
                      f"{', '.join(version.names)}; nothing new written")
    else:
        console.print(f"{version.name} {version.id}  {size}")


def version_record(version, **extra: Any) -> dict[str, Any]:
    """What a command that made (or found) a version prints with ``--format json``."""
    return {"kind": "version", "name": version.name, "id": version.id, "names": version.names,
            "task": version.task, "episodes": len(version), "steps": version.manifest["steps"],
            "op": version.manifest["op"]["kind"], "params": version.manifest["op"]["params"],
            "parents": version.parents, "reused": bool(version.reused), **extra}


def policy_record(rec, **extra: Any) -> dict[str, Any]:
    """What a command that trained a policy prints with ``--format json``."""
    card = rec.card
    return {"kind": "policy", "name": rec.name, "id": rec.id, "names": list(rec.names),
            "task": card.get("task"), "algo": card.get("algo"), "dataset": card.get("dataset"),
            "init": card.get("init"), "metrics": card.get("metrics"), **extra}
