"""An ``irpo-data`` command line, quoted for a POSIX shell, from its words and options."""

from __future__ import annotations

import shlex
from typing import Any


def command(*words: Any) -> str:
    """``irpo-data`` and ``words``, quoted for a POSIX shell; None-valued options dropped."""
    out = ["irpo-data"]
    items = list(words)
    n = 0
    while n < len(items):
        word = items[n]
        if isinstance(word, str) and word.startswith("--") and n + 1 < len(items):
            value = items[n + 1]
            if value is not None:
                out += [word, _text(value)]
            n += 2
            continue
        out.append(_text(word))
        n += 1
    return " ".join(shlex.quote(w) for w in out)


def _text(value: Any) -> str:
    if isinstance(value, list):
        return ",".join(_text(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)
