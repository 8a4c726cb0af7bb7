"""``--help`` as a reader sees it at any width: paragraphs rewrapped, no word left alone.

Typer renders help through rich (``typer.rich_utils``). Left as it is, at 80 columns it keeps the
docstrings' own line breaks (written for the source's 100 columns, so a short line follows every
long one), puts ``[default: …]`` and ``[required]`` on lines of their own, and wraps greedily, so
a paragraph often ends in one word on a line by itself; and its options table gives the names,
negative names, types and help a column each, so at 80 columns the help is left some 20. The
replacements :func:`install` makes: a help text is one :class:`Paragraphs` (single line breaks
read as spaces, a blank line ends a paragraph); an option's help, default and required mark are
one such text, wrapped together; a number's range goes under its type; and an options table
(:class:`OptionsTable`) has three columns: the required mark, the names and type, and the help,
which takes the rest of the width.
"""

from __future__ import annotations

import re

from rich.console import Console
from rich.table import Table
from rich.text import Lines, Text

LINE_BREAK = re.compile(r"(?<!\n)\n(?!\n)")
"""A single line break inside a paragraph (a blank line, two of them, ends the paragraph)."""


def _words(line: Text) -> int:
    return len(line.plain.split())


class Paragraphs(Text):
    """Text whose wrapping never ends a paragraph with one word alone on its line: such a
    paragraph is wrapped again a little narrower, which takes a word of the line above with it
    (the narrowest width tried is half the given one; a paragraph that cannot be mended, one
    long word, is left as rich wraps it)."""

    def wrap(self, console: Console, width: int, **options) -> Lines:
        lines = Lines()
        for paragraph in self.split("\n", allow_blank=True):
            lines.extend(_mended(paragraph, console, width, options))
        return lines


def _mended(paragraph: Text, console: Console, width: int, options: dict) -> Lines:
    wrapped = Text.wrap(paragraph, console, width, **options)
    if len(wrapped) < 2 or _words(wrapped[-1]) != 1:
        return wrapped
    for narrower in range(width - 1, width // 2, -1):
        again = Text.wrap(paragraph, console, narrower, **options)
        if _words(again[-1]) > 1 and all(_words(line) for line in again):
            return again
    return wrapped


def paragraphs(text: Text | str) -> Paragraphs:
    """``text`` as :class:`Paragraphs`, its styles kept and single line breaks made spaces
    (a line starting with click's ``\\b`` marker keeps its breaks)."""
    text = Text(text) if isinstance(text, str) else text
    plain = text.plain if "\b" in text.plain else LINE_BREAK.sub(" ", text.plain)
    return Paragraphs(plain, style=text.style, justify=text.justify, overflow=text.overflow,
                      end=text.end, spans=list(text.spans))


class OptionsTable(Table):
    """Typer's options table in three columns: its rows come as (required mark,) long names,
    short names (an argument's name), negative long and short names, type, help; the names
    become one cell, followed by the type (a number's range on the line below), never wrapped,
    and the help column takes the width left. A table given its columns first (the commands
    panel) is left as it is."""

    def add_row(self, *cells, **kwargs) -> None:
        if len(cells) < 6 or (self.columns and len(self.columns) != 3):
            return super().add_row(*cells, **kwargs)
        *mark, long, short, negative, negative_short, types, help_ = cells
        names = Text(" ").join(t for t in (long, short) if t.plain)
        negatives = Text(" ").join(t for t in (negative, negative_short) if t.plain)
        if negatives.plain:
            names.append("/").append_text(negatives)
        if types.plain:
            names.append(" ").append_text(types)
        super().add_row(*(mark or [""]), names, help_, **kwargs)
        self.columns[1].no_wrap = True
        self.columns[2].ratio = 1


def install() -> None:
    """Route typer's help rendering through :class:`Paragraphs` (idempotent)."""
    from typer import rich_utils

    if getattr(rich_utils, "_irpo_help_text", False):
        return
    make_text, parameter_help = rich_utils._make_rich_text, rich_utils._get_parameter_help

    def _make_rich_text(**kwargs):
        made = make_text(**kwargs)
        return paragraphs(made) if isinstance(made, Text) else made

    def _get_parameter_help(**kwargs):
        items = parameter_help(**kwargs).renderables  # help, [default: …], [required]
        if not all(isinstance(item, Text) for item in items):
            return parameter_help(**kwargs)
        return paragraphs(Text(" ").join(item for item in items if item.plain))

    rich_utils._make_rich_text = _make_rich_text
    rich_utils._get_parameter_help = _get_parameter_help
    rich_utils.Table = OptionsTable
    rich_utils.RANGE_STRING = "\n  [{}]"  # a number's range on a line of its own, under the names
    rich_utils._irpo_help_text = True
