"""How much an import may unpack: every importer adds up what a dataset's arrays take once
decompressed, from the file's own declarations (HDF5 shapes, Parquet row groups, Minari's spaces
and step counts), and refuses a dataset over the limit before reading its data.

A compressed file is small on disk and any size in memory (a 1 MB gzip HDF5 can declare 1 GB of
zeros), so the size on disk bounds nothing. The limit is :data:`DEFAULT_LIMIT` unless the
environment variable :data:`LIMIT_ENV` gives another (``8GB``, ``512MiB``, or bytes).
"""

from __future__ import annotations

import os
import re

from irpo_data.base.errors import InvalidData

LIMIT_ENV = "IRPO_IMPORT_LIMIT"
DEFAULT_LIMIT = 2**30
"""1 GiB of arrays: a D4RL or Minari MuJoCo dataset of 1M steps with its infos fits."""

_UNITS = {"": 1, "B": 1, "KB": 10**3, "MB": 10**6, "GB": 10**9, "TB": 10**12,
          "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


def import_limit() -> int:
    """The most bytes an import may unpack: ``$IRPO_IMPORT_LIMIT`` else :data:`DEFAULT_LIMIT`;
    anything but a size (``8GB``, ``512MiB``, ``1000000``) is one line naming the variable."""
    raw = os.environ.get(LIMIT_ENV, "").strip()
    if not raw:
        return DEFAULT_LIMIT
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]+)?)\s*([KMGT]?I?B)?", raw.upper())
    if not m or (m.group(2) or "") not in _UNITS:
        raise InvalidData(f"{LIMIT_ENV}={raw[:40]!r} is not a size such as 8GB or 512MiB")
    return int(float(m.group(1)) * _UNITS[m.group(2) or ""])


def limit_text(limit: int) -> str:
    """A number of bytes as the limit's line shows it (``1 GiB``, ``64 MiB``, ``1,500 bytes``)."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if limit >= size:
            return f"{limit / size:,.4g} {unit}"
    return f"{limit:,} bytes"


def check_unpacked(nbytes: int, what: str) -> None:
    """Refuse ``what`` (a file or dataset) whose arrays take ``nbytes`` unpacked, when that is
    more than the import limit: one line with both sizes and how to raise the limit."""
    limit = import_limit()
    if nbytes > limit:
        raise InvalidData(f"{what} unpacks to {limit_text(nbytes)}, more than the import limit "
                          f"of {limit_text(limit)}; refused before reading it (set "
                          f"{LIMIT_ENV}, e.g. {LIMIT_ENV}=8GB, to allow more)")
