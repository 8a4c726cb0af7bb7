"""The source of an imported version, checked again: the file or folder its manifest names must
still be there with the checksum it had when it was imported.

An import records where it read from and a sha256 of what it read (``op.params``): D4RL the HDF5
file (``file``, ``checksum`` = the file's sha256), Parquet the exported folder (``folder``,
``checksum`` over its two files), Minari the dataset (``dataset``: its id or folder,
``checksum`` over every file of its ``data`` folder). Rebuilding the version reads that source
again, so a source that is gone or changed is refused before anything is rebuilt.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from irpo_data.base.errors import InvalidData
from irpo_data.base.fsutil import sha256_file

FORMATS = ("d4rl", "parquet", "minari")


def source_path(params: dict[str, Any]) -> str:
    """What the import read, as its manifest names it (a file, a folder or a Minari id)."""
    fmt = params.get("format")
    key = {"d4rl": "file", "parquet": "folder", "minari": "dataset"}.get(str(fmt))
    if key is None or not isinstance(params.get(key), str):
        raise InvalidData(f"an import of format {fmt!r} records no source file")
    return params[key]


def check_source(params: dict[str, Any], label: str) -> None:
    """Refuse, in one line naming the file, the source of import ``label`` when it is missing or
    its checksum is not the one ``params`` (the import's ``op.params``) records."""
    fmt = params.get("format")
    where = source_path(params)
    if fmt == "d4rl":
        path = Path(where)
        _present(path, label)
        digest = sha256_file(path)
    elif fmt == "parquet":
        from irpo_data.interop.parquet import EPISODES, STEPS, folder_checksum

        folder = Path(where)
        for name in (STEPS, EPISODES):
            _present(folder / name, label)
        digest = folder_checksum(folder)
    else:
        from irpo_data.interop.minari import METADATA, dataset_checksum, resolve_dataset

        try:
            data, _ = resolve_dataset(where)
        except InvalidData:
            raise InvalidData(f"cannot rebuild {label}: its source, the Minari dataset {where}, "
                              f"is missing (no {METADATA} there)") from None
        digest = dataset_checksum(data)
    recorded = params.get("checksum")
    if digest != recorded:
        raise InvalidData(f"cannot rebuild {label}: its source {where} has changed since it was "
                          f"imported (sha256 {digest[:12]}…, the manifest records "
                          f"{str(recorded)[:12]}…)")


def _present(path: Path, label: str) -> None:
    if not path.is_file():
        raise InvalidData(f"cannot rebuild {label}: its source {path} is missing")
