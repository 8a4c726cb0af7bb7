"""Options defined once: a flag's help and default come from the config dataclass it sets.

``cycle``'s flags set :class:`irpo_train.task.cycle_config.CycleConfig` and ``train ppo``'s the
fields of :class:`irpo_train.task.ppo_config.KLPPOConfig`; their help is the field's help (its
metadata, :func:`irpo_train.base.settings.help_of`) and their default the field's default (or,
for ``train ppo``, the task card's preset, named in the help). The config modules import neither
torch nor numpy, so reading the classes costs the CLI's start-up nothing.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from irpo_train.base.settings import help_of
from irpo_train.task.cycle_config import CycleConfig
from irpo_train.task.ppo_config import KLPPOConfig

if TYPE_CHECKING:
    from irpo_data.store import Store

MISSING = object()


def store_option(role: str = "") -> Any:
    """The ``--store`` option of every command; ``role`` says what the command does with it
    (``sweep``: every run writes into it)."""
    what = f"Store folder or s3://bucket/prefix{' ' + role if role else ''}"
    return typer.Option("--store", help=f"{what} (else $IRPO_STORE, else ./irpo-store).",
                        show_default=False)


StoreOpt = Annotated[str | None, store_option()]


def ref_argument(metavar: str) -> Any:
    """The argument of a command that takes any of a version, a policy or a run."""
    return typer.Argument(help="A version, policy or run: name, id or prefix.", metavar=metavar)


def open_named(store: str | None) -> Store:
    """The store that ``--store`` names (else ``$IRPO_STORE``, else ``./irpo-store``); irpo_data
    is imported here, not at start-up."""
    from irpo_data import open_store

    return open_store(store)


def use_card(path: Path | None) -> Path | None:
    """``--card PATH``: the task card in that file is known to this command (checked like a
    built-in card; one line naming the field when it is not)."""
    if path is not None:
        from irpo_data.task.card import use_card_file

        use_card_file(path)
    return path


CardOpt = Annotated[Path | None, typer.Option(
    "--card", help="A task card file (TOML) for a task of your own: --task and the versions "
    "and policies of that task then use it (`irpo-data card add` keeps it in the store).",
    callback=use_card, show_default=False)]


def use_trust(trust: bool) -> bool:
    """``--trust-card-code``: this command may import the code its task card names."""
    if trust:
        from irpo_train.tasks.card_code import trust_card_code

        trust_card_code()
    return trust


TrustOpt = Annotated[bool, typer.Option(
    "--trust-card-code", help="Run the code (module:Class) that a task card from a store, a "
    "file or another package names for its env, demonstrators or play actor. A card is data: "
    "without this flag such code is refused (the shipped cards' code always runs).",
    callback=use_trust)]


def comma_list(text: str, kind: type, flag: str, note: str = "") -> list:
    """``--flag a,b,c`` as a list of ``kind``; an empty item or one that is not a ``kind`` is
    one line naming the flag (``note``: what it takes, said after the empty-item refusal)."""
    from irpo_data.base.errors import InvalidData

    items = [x.strip() for x in text.split(",")]
    if not all(items):
        raise InvalidData(f"{flag} {text!r} has an empty item: give values separated by commas"
                          + (f", {note}" if note else ""))
    try:
        return [kind(x) for x in items]
    except ValueError:
        word = {float: "numbers", int: "integers"}.get(kind, "values")
        raise InvalidData(f"{flag} takes {word} separated by commas, not {text!r}") from None


@dataclass(frozen=True)
class FieldDoc:
    name: str
    default: Any
    doc: str


@cache
def fields_of(config: type) -> dict[str, FieldDoc]:
    """The fields of the dataclass ``config``: default (MISSING where it has none) and help."""
    docs = help_of(config)
    out: dict[str, FieldDoc] = {}
    for f in dataclasses.fields(config):
        value = f.default_factory() if f.default_factory is not dataclasses.MISSING else (
            MISSING if f.default is dataclasses.MISSING else f.default)
        out[f.name] = FieldDoc(f.name, value, _clean(docs[f.name]))
    return out


def _clean(doc: str) -> str:
    """One paragraph of plain text: rst literals unquoted, whitespace collapsed."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc.split("\n\n")[0])
    text = text.replace("``", "").replace("(None: ", "(default: ")
    return re.sub(r"\s+", " ", text).strip()


CYCLE = CycleConfig
PPO = KLPPOConfig


def default(of: type, name: str) -> Any:
    """The dataclass's default of field ``name``: the CLI's default is the library's."""
    value = fields_of(of)[name].default
    if value is MISSING:
        raise KeyError(f"{of.__name__}.{name} has no default")
    return value


def option(of: type, name: str, *flags: str, note: str = "",
           show_default: bool = True) -> Any:
    """A typer option for field ``name`` of ``of``, with its help (and ``note``)."""
    doc = fields_of(of)[name].doc
    text = f"{doc} {note}".strip()
    return typer.Option(*flags, help=text, show_default=show_default)


@cache
def _card_ppo(task: str) -> dict[str, Any]:
    """The ``[ppo]`` table of a card's TOML as it is, read once (help text only: checking the
    card would load numpy at start-up); {} where the card folder (IRPO_TASKS) lacks it."""
    import tomllib

    from irpo_data.task.card import cards_dir

    try:
        raw = tomllib.loads((cards_dir() / f"{task}.toml").read_text()).get("ppo", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return raw if isinstance(raw, dict) else {}


def preset_note(name: str, task: str = "reach") -> str:
    """``(default: the preset's; reach authors: 8, paper: 1)``: the card's preset values of
    KLPPOConfig field ``name``, else the dataclass's default."""
    raw = _card_ppo(task)
    if not raw:
        return ""
    base = fields_of(PPO)[name].default
    values = [f"{preset}: {_shown(table.get(name, base))}" for preset, table in raw.items()
              if isinstance(table, dict)]
    return f"(default: the preset's; {task} " + ", ".join(values) + ")" if values else ""


def _shown(value: Any) -> str:
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)


def ppo_option(name: str, *flags: str, note: str = "") -> Any:
    """A ``train ppo`` option for KLPPOConfig field ``name``: None means the preset's value."""
    return option(PPO, name, *flags, note=f"{note} {preset_note(name)}".strip(),
                  show_default=False)
