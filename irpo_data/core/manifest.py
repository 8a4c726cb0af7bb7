"""What a version is: its manifest, its id (sha256 of the manifest's content), code version, time.

A manifest is a JSON object. Its *core* (everything but ``id``, ``created`` and ``code_version``)
names the episodes file by checksum, the segments by checksum, the step schema, the task, the
operation and the parents; the version id is the sha256 of the core, canonically serialised. So a
manifest that reads back must hash to the id of the folder it lives in, and one that does not is
damaged (:func:`check_manifest`).
"""

from __future__ import annotations

import hashlib
import json
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from irpo_data.base import fsutil

FORMAT = 1
VOLATILE = ("id", "created", "code_version")
HEX_ID = re.compile(r"[0-9a-f]{64}")
PLAIN_FILE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}")


class ManifestDamaged(ValueError):
    """A manifest that cannot be what it claims; ``str(e)`` says why (callers add the path)."""


def is_id(text: object) -> bool:
    """``text`` is a full id: exactly 64 lower-case hex characters."""
    return isinstance(text, str) and HEX_ID.fullmatch(text) is not None


def code_version() -> str:
    try:
        from importlib.metadata import version

        return version("irpo-data")
    except Exception:  # noqa: BLE001 - running from a bare checkout
        return "unknown"


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def version_id(core: dict[str, Any]) -> str:
    """The id of a version: sha256 of its manifest's core, canonically serialised."""
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()


def core_of(manifest: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in manifest.items() if k not in VOLATILE}


def grid_meta(task: str | None) -> dict[str, Any] | None:
    """The task's goal grid as the manifest records it (boost refuses versions whose differ)."""
    from irpo_data.task.card import load_task

    card = load_task(task) if task else None
    if card is None or card.grid is None:
        return None
    axes = [[a.name, a.start, a.step, a.count] for a in card.grid.axes]
    return {"size": card.grid.size, "axes": axes}


def build(core: dict[str, Any]) -> dict[str, Any]:
    """The full manifest of ``core``: its id, then the core, then when and by what it was made."""
    return {"id": version_id(core), **core, "created": now(), "code_version": code_version()}


def read_manifest(path: Path, vid: str) -> dict[str, Any]:
    """The manifest at ``path`` of version ``vid``, checked (:func:`check_manifest`); raises
    :class:`ManifestDamaged` (or ``OSError`` when it cannot be read at all)."""
    try:
        manifest = fsutil.parse_json(path.read_bytes())
    except (ValueError, UnicodeDecodeError):
        raise ManifestDamaged("not JSON") from None
    check_manifest(manifest, vid)
    return manifest


def check_manifest(manifest: Any, vid: str) -> None:
    """A manifest is a JSON object whose core hashes to ``vid``, whose segments are ids and whose
    files are plain names with checksums: anything else could point a read outside the store."""
    if not isinstance(manifest, dict):
        raise ManifestDamaged(f"a JSON {type(manifest).__name__}, not an object")
    segments, files = manifest.get("segments"), manifest.get("files")
    if not isinstance(segments, list) or not all(is_id(s) for s in segments):
        raise ManifestDamaged("its segments are not a list of checksums")
    if not isinstance(files, dict) or "episodes.parquet" not in files or not all(
        isinstance(k, str) and PLAIN_FILE.fullmatch(k) and is_id(v) for k, v in files.items()
    ):
        raise ManifestDamaged("its files are not plain names with checksums")
    if manifest.get("id") != vid or version_id(core_of(manifest)) != vid:
        raise ManifestDamaged("its content does not hash to its id")
    for key, kind in (("schema", dict), ("op", dict), ("parents", list), ("episodes", int),
                      ("steps", int)):
        if not isinstance(manifest.get(key), kind):
            raise ManifestDamaged(f"{key!r} is missing or not a {kind.__name__}")
