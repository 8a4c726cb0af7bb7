"""Task cards of your own: ``card add`` keeps one in the store, ``cards`` lists every known one.

A card comes from the package (the built-in tasks), from a file (``--card PATH`` on any command
that takes ``--task``), from the store (``card add``, then known to every command on that
store), or from an installed package (the ``irpo_data.cards`` entry-point group).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from irpo_cli.options import StoreOpt, open_named
from irpo_cli.output import (
    CreatedFormatOpt,
    FormatOpt,
    OutOpt,
    console,
    emit_record,
    emit_rows,
    notice,
)

card_app = typer.Typer(help="Task cards of your own, kept in the store.", no_args_is_help=True)


@card_app.command("add")
def card_add(path: Annotated[Path, typer.Argument(help="The card: a TOML file.",
                                                  metavar="PATH", show_default=False)],
             fmt: CreatedFormatOpt = "table", store: StoreOpt = None) -> None:
    """Keep the task card at PATH in the store (cards/<name>.toml): every command on this store
    then knows its task. Checked like a built-in card (one line naming the field that is
    wrong); a card of that name with other content is refused."""
    card = open_named(store).add_card(path)
    cells = card.grid.size if card.grid is not None else 1
    if fmt == "json":
        emit_record({"kind": "card", "name": card.name, "env_id": card.env_id, "cells": cells,
                     "default_f": card.default_f}, "json")
    else:
        console.print(f"{card.name}: env {card.env_id}, {cells} goal cell(s), "
                      f"f = {card.default_f}")


def cards(store: StoreOpt = None, fmt: FormatOpt = "table", out: OutOpt = None) -> None:
    """Every task card known here: name, source (built-in, store, file, package), env id, goal
    cells and default f."""
    from irpo_data.store import store_named
    from irpo_data.task.card import SKIPPED, card_source, known_cards

    if store_named(store):
        open_named(store)  # its cards join the list
    rows = [{"name": card.name, "source": card_source(card.name), "env_id": card.env_id,
             "cells": card.grid.size if card.grid is not None else 1,
             "default_f": card.default_f} for card in known_cards()]
    for where, why in SKIPPED.items():
        notice(f"skipped {where}: {why}")
    emit_rows(rows, fmt, out)


def register(app: typer.Typer) -> None:
    app.add_typer(card_app, name="card")
    app.command()(cards)
