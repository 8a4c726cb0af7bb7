"""Every command's --help at 80 columns: no word alone on a line, the help column wide enough to
read, nothing past the width."""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from irpo_cli.app import app

WIDTH = 80
CELL = re.compile(r"\S+(?: \S+)*")  # a cell: words one space apart (columns are two or more)


def command_paths() -> list[tuple[str, ...]]:
    """Every command and group of the app, as its words (the app itself is ``()``)."""
    root = typer.main.get_command(app)
    found: list[tuple[str, ...]] = []

    def walk(command, path: tuple[str, ...]) -> None:
        found.append(path)
        if hasattr(command, "list_commands"):
            ctx = typer._click.Context(command)
            for name in command.list_commands(ctx):
                walk(command.get_command(ctx, name), (*path, name))

    walk(root, ())
    return found


def rendered_help(path: tuple[str, ...], width: int = WIDTH) -> str:
    result = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": str(width)})
    assert result.exit_code == 0, result.output
    return result.output


def lone_words(text: str) -> list[str]:
    """Lines where one word sits alone although the text it belongs to goes on from the line
    above: in a panel's help column (a row's second help line and later), and in the
    command's description (a paragraph's second line and later)."""
    found: list[str] = []
    lines = text.splitlines()
    panel: list[str] | None = None
    for i, line in enumerate(lines):
        if line.startswith("╭"):
            panel = []
        elif line.startswith("╰"):
            found += _lone_in_panel(panel or [])
            panel = None
        elif panel is not None:
            panel.append(line.strip()[1:-1])
        elif (len(line.split()) == 1 and i and lines[i - 1].strip()
              and not lines[i - 1].lstrip().startswith("Usage:")):
            found.append(line)
    return found


def _lone_in_panel(rows: list[str]) -> list[str]:
    """A panel's lines: the help column starts where the first line's last cell does; a line
    whose name part starts at the names' indent begins a row (the type lines under a name
    are indented further)."""
    cells = [[(m.start(), m.group()) for m in CELL.finditer(r)] for r in rows]
    starts = [c[-1][0] for c in cells if len(c) > 1]
    if not starts:
        return []
    help_at = min(starts)
    indent = min(c[0][0] for c in cells if c and c[0][0] < help_at) if any(
        c and c[0][0] < help_at for c in cells) else help_at
    found, words_before = [], 0
    for row, line_cells in zip(rows, cells, strict=True):
        names = [t for at, t in line_cells if at < help_at]
        help_words = row[help_at:].split()
        new_row = bool(names) and next(at for at, _ in line_cells) <= indent + 2 and not (
            names[0].startswith(("<", "[")))
        if new_row:
            words_before = 0
        if len(help_words) == 1 and words_before:
            found.append(row)
        words_before += len(help_words)
    return found


def help_column_width(text: str) -> int:
    """The narrowest help column of the text's option panels (the width its rows' help
    words may fill)."""
    widths = []
    for panel in re.findall(r"╭─ Options.*?\n(.*?)╰", text, re.S):
        rows = [r.strip()[1:-1] for r in panel.splitlines()]
        starts = [m[-1].start() for m in (list(CELL.finditer(r)) for r in rows) if len(m) > 1]
        if starts:
            widths.append(len(rows[0]) - min(starts))
    return min(widths, default=WIDTH)


PATHS = command_paths()


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(p) or "irpo-data")
def test_help_at_80_columns_leaves_no_word_alone(path):
    text = rendered_help(path)
    assert lone_words(text) == [], f"irpo-data {' '.join(path)} --help:\n{text}"
    assert max(len(line) for line in text.splitlines()) <= WIDTH
    assert help_column_width(text) >= 36, text


def test_the_checks_find_a_lone_word_and_a_narrow_column():
    """The checks themselves: rich's own rendering (a word alone, the 20-column help of
    typer's six-column table) is caught."""
    alone = ("╭─ Options ──╮\n"
             "│ --steps   <int>    PPO's budget in env steps (Table 8:        │\n"
             "│                    train_steps).                              │\n"
             "│ --lr      <float>  Adam's learning rate.                      │\n"
             "╰─────╯\n")
    assert [line.strip() for line in lone_words(alone)] == ["train_steps)."]
    assert lone_words(" Compare two versions in cells and in episodes: cells\n replaced\n") == [
        " replaced"]
    assert help_column_width(alone) < 50
    assert lone_words(alone.replace("train_steps).", "train_steps) here.")) == []


def test_many_commands_are_checked():
    assert {("train", "ppo"), ("cycle",), ("sql",), ()} <= set(PATHS)
    assert len(PATHS) > 30
