"""The fields of the trainers' config dataclasses, each with its help text in its metadata.

``name: int = setting(3, "help")`` is ``field(default=3, metadata={"help": ...})``: the help
travels with the class, so the CLI reads a flag's help and default from the class itself at run
time (:func:`help_of`, ``dataclasses.fields``) rather than from its source; the config modules
import neither torch nor numpy, so that costs the CLI's start-up nothing.
"""

from __future__ import annotations

import dataclasses
import textwrap
from collections.abc import Callable
from typing import Any


def setting(default: Any = dataclasses.MISSING, help: str = "", *,
            factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field with ``default`` (or a ``factory`` of it) and its ``help``."""
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata={"help": help})
    return dataclasses.field(default=default, metadata={"help": help})


def help_of(config: type) -> dict[str, str]:
    """Each field of the dataclass ``config`` -> its help text (indentation removed; "" for a
    field given without :func:`setting`)."""
    return {f.name: textwrap.dedent(f.metadata.get("help", "")).strip()
            for f in dataclasses.fields(config)}
