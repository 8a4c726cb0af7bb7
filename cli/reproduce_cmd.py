"""``irpo-data reproduce TARGET [--check]``: rebuild a version, a policy or a run from its
lineage in a scratch store and compare every id (:func:`irpo_train.replay.reproduce.reproduce`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from irpo_cli.options import StoreOpt, TrustOpt, open_named, ref_argument
from irpo_cli.output import CreatedFormatOpt, Format, emit_record, emit_rows, notice, short


def reproduce(
    target: Annotated[str, ref_argument("TARGET")],
    check: Annotated[bool, typer.Option(
        "--check", help="Print per node same or differs, with the first field that differs; "
        "exit 1 when any node differs.")] = False,
    scratch: Annotated[Path | None, typer.Option(
        "--scratch", help="Rebuild into this new folder and keep it (default: a temporary "
        "store, removed at the end).", show_default=False)] = None,
    workers: Annotated[int, typer.Option("--workers", help="Environment processes.")] = 1,
    trust: TrustOpt = False,
    fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """Rebuild TARGET and its whole lineage from the recorded ops, parameters and seeds (imports
    from their source files), in a scratch store; the store is only read."""
    from irpo_cli.train_cmds import _Bars
    from irpo_train.replay.reproduce import reproduce as rebuild

    s = open_named(store)

    def progress(done: int, total: int, node) -> None:
        notice(f"reproduce {done + 1}/{total}: {node.kind} {node.label} ({node.op})")

    result = rebuild(s, target, scratch=scratch, reporter=_Bars(), progress=progress,
                     workers=workers)
    rows = [_row(n, check) for n in result.nodes]
    if fmt == Format.json:
        emit_record({"target": target, "kind": result.kind, "same": result.same,
                     "scratch": result.scratch, "nodes": [n.to_dict() for n in result.nodes]},
                    "json")
    else:
        emit_rows(rows, fmt, title=f"reproduce {target}")
    _summary(result)
    if check and not result.same:
        raise typer.Exit(1)


def _row(node, check: bool) -> dict[str, Any]:
    row = {"node": node.label, "kind": node.kind, "op": node.op}
    if check:
        return row | {"check": node.status, "first difference": _difference(node)}
    return row | {"recorded": short(node.id), "rebuilt": short(node.rebuilt),
                  "same": node.status == "same"}


def _difference(node) -> str:
    parts = [] if node.field is None else [
        f"{node.field}: {_value(node.recorded_value)} -> {_value(node.rebuilt_value)}"]
    return "; ".join(parts + ([node.note] if node.note else []))


def _value(value: Any) -> str:
    text = "null" if value is None else str(value)
    return text if len(text) <= 40 else text[:12] + "…"


def _summary(result) -> None:
    differ = [n for n in result.nodes if n.status != "same"]
    if not differ:
        notice(f"all {len(result.nodes)} nodes rebuilt with their recorded ids")
    else:
        first = differ[0]
        why = first.field or first.note or first.status
        notice(f"{len(differ)} of {len(result.nodes)} nodes differ; the first is "
               f"{first.kind} {first.label} ({why})")
    if result.scratch:
        notice(f"the rebuilt store is kept at {result.scratch}")
