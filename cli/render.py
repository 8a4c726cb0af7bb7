"""Rendering of library results: rich tables, CSV, JSON, Parquet. No logic of the commands."""

from __future__ import annotations

import csv
import io
import json
import sys
from enum import StrEnum
from pathlib import Path
from typing import Any

import pyarrow as pa
from rich.console import Console
from rich.table import Table

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True, markup=False, highlight=False)


class Format(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"
    parquet = "parquet"


def short(vid: str | None) -> str:
    return vid[:12] if vid else ""


def rows_table(rows: list[dict[str, Any]], title: str | None = None,
               compact: bool = False) -> Table:
    """One row per dict; ``compact`` drops the vertical rules so wide tables fit 80 columns."""
    from rich import box

    table = Table(title=title, show_lines=False, pad_edge=not compact,
                  box=box.SIMPLE_HEAD if compact else box.HEAVY_HEAD)
    columns = list(rows[0]) if rows else []
    cells = [[_cell(r[c]) for c in columns] for r in rows]
    for i, c in enumerate(columns):
        # compact tables keep every cell whole; the terminal may wrap the line instead
        widest = max([len(str(c)), *(len(row[i]) for row in cells)])
        table.add_column(str(c), no_wrap=compact, min_width=widest if compact else None)
    for row in cells:
        table.add_row(*row)
    return table


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return ", ".join(_cell(x) for x in v)
    return "" if v is None else str(v)


def emit_arrow(table: pa.Table, fmt: Format, out: Path | None) -> None:
    """Write a query result in ``fmt`` to ``out`` (or stdout; parquet needs ``out``)."""
    if fmt is Format.parquet:
        import pyarrow.parquet as pq

        if out is None:
            raise SystemExit("error: --format parquet needs --out FILE")
        pq.write_table(table, out)
        err_console.print(f"wrote {table.num_rows} rows to {out}")
        return
    rows = table.to_pylist()
    if fmt is Format.table and out is None:
        console.print(rows_table(rows))
        return
    text = _to_text(rows, table.column_names, fmt)
    if out is None:
        sys.stdout.write(text)
    else:
        Path(out).write_text(text)
        err_console.print(f"wrote {table.num_rows} rows to {out}")


def _to_text(rows: list[dict[str, Any]], columns: list[str], fmt: Format) -> str:
    if fmt is Format.json:
        return json.dumps(rows, default=str, indent=2) + "\n"
    buf = io.StringIO()
    if fmt is Format.table:
        Console(file=buf, width=200).print(rows_table(rows))
        return buf.getvalue()
    writer = csv.writer(buf)
    writer.writerow(columns)
    for r in rows:
        writer.writerow([_cell(r[c]) for c in columns])
    return buf.getvalue()


def emit_record(record: dict[str, Any], fmt: Format, title: str | None = None) -> None:
    """One record (stats, diff): a two-column table or JSON."""
    if fmt is Format.json:
        sys.stdout.write(json.dumps(record, default=str, indent=2) + "\n")
        return
    table = Table(title=title, show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for k, v in record.items():
        table.add_row(k, _cell(v) if not isinstance(v, dict) else json.dumps(v))
    console.print(table)
