"""The CLI reference, ``docs/cli.md``, written from the app itself:
``python -m irpo_cli.reference docs/cli.md`` (no argument: to stdout).

Typer's own ``typer irpo_cli.app utils docs`` renders every help text through rich's HTML
export, which writes quotes and apostrophes as HTML entities (``&quot;``, ``&#x27;``) that a
Markdown reader shows literally; this writes the same Markdown from the plain help texts."""

from __future__ import annotations

import sys
from pathlib import Path


def reference() -> str:
    """The Markdown reference of every command and option of ``irpo-data``."""
    import typer
    from typer.cli import get_docs_for_click

    from irpo_cli.app import app

    command = typer.main.get_command(app)
    docs = get_docs_for_click(obj=command, ctx=typer.Context(command), name="irpo-data")
    return f"{docs.strip()}\n"


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    text = reference()
    if args:
        Path(args[0]).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
