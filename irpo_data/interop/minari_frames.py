"""Minari's JPEG-encoded frames, read and written as the bytes they are.

With ``jpeg_encoding`` on, Minari keeps each frame of an image space as the JPEG file of that
frame: in hdf5 one dataset per leaf, ``(T, L)`` uint8 where every file has L bytes, else a
variable-length uint8 dataset; in arrow a ``binary`` column. The store keeps those bytes
(a ``binary`` column), so nothing is decoded on import and an export writes the same files back:
``minari.load_dataset`` of the export decodes to the very pixels of the original.

Minari's writers encode frames themselves, so an export hands them black frames of the right
shape in place of each encoded leaf and then puts the stored bytes where those landed
(:func:`put_frames`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from irpo_data.interop.minari_spaces import hdf5_path, objects

Patch = tuple[str, tuple, np.ndarray]
"""Where encoded frames go: ``("observations" | "actions", leaf path, bytes per step)``."""


def frames_of_hdf5(dataset: Any) -> np.ndarray:
    """An hdf5 dataset of JPEG files (fixed or variable length rows) as bytes per step."""
    return objects([np.asarray(row, np.uint8).tobytes() for row in dataset[()]])


def frames_of_arrow(column: pa.Array) -> np.ndarray:
    """An arrow binary column of JPEG files as bytes per step."""
    return objects(column.to_pylist())


def placeholder(shape: tuple[int, ...], n: int) -> np.ndarray:
    """Black frames for Minari's writer to encode where stored bytes will go."""
    return np.zeros((n, *shape), np.uint8)


def put_frames(data: Path, backend: str, episode_id: int, patches: list[Patch]) -> None:
    """Put each patch's bytes in place of what Minari wrote for that leaf of the episode."""
    if not patches:
        return
    if backend == "hdf5":
        _put_hdf5(data / "main_data.hdf5", episode_id, patches)
    else:
        _put_arrow(data / str(episode_id), backend, patches)


def _put_hdf5(path: Path, episode_id: int, patches: list[Patch]) -> None:
    import h5py

    with h5py.File(path, "a") as f:
        for part, parts, frames in patches:
            name = "/".join(p for p in (f"episode_{episode_id}", part, hdf5_path(parts)) if p)
            del f[name]
            rows = [np.frombuffer(b, np.uint8) for b in frames]
            if len({len(r) for r in rows}) == 1:  # what Minari writes for files of one size
                f.create_dataset(name, data=np.stack(rows), chunks=True)
            else:
                ds = f.create_dataset(name, (len(rows),), dtype=h5py.vlen_dtype(np.uint8),
                                      chunks=True)
                for i, r in enumerate(rows):
                    ds[i] = r


def _replaced(column: pa.Array, parts: tuple, new: pa.Array) -> pa.Array:
    """``column`` with the leaf at ``parts`` (struct fields by name, a Tuple's by index)
    replaced by ``new``."""
    if not parts:
        return new
    fields = list(column.type)
    names = [f.name for f in fields]
    i = names.index(str(parts[0]))
    children = [column.field(j) for j in range(len(fields))]
    children[i] = _replaced(children[i], parts[1:], new)
    fields[i] = fields[i].with_type(children[i].type)
    return pa.StructArray.from_arrays(children, fields=fields)


def _put_arrow(folder: Path, fmt: str, patches: list[Patch]) -> None:
    import pyarrow.ipc as ipc

    files = sorted(folder.glob(f"*.{fmt}"))
    if len(files) != 1:
        raise ValueError(f"{folder} holds {len(files)} .{fmt} files where Minari writes one")
    with pa.OSFile(str(files[0])) as source:
        table = ipc.open_file(source).read_all().combine_chunks()
    for part, parts, frames in patches:
        i = table.schema.get_field_index(part)
        column = _replaced(table.column(part).chunk(0), parts,
                           pa.array(frames.tolist(), pa.binary()))
        table = table.set_column(i, table.schema.field(i).with_type(column.type), column)
    tmp = files[0].with_name(f".{files[0].name}.tmp")
    with pa.OSFile(str(tmp), "wb") as sink, ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)
    os.replace(tmp, files[0])
