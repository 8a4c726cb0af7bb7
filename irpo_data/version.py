"""A version: an immutable episodes table over segments, and the loader that trainers use."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from irpo_data.errors import InvalidData
from irpo_data.schema import column_to_numpy

if TYPE_CHECKING:
    from irpo_data.store import Store

# Runs of contiguous rows up to this many are copied slice by slice; more go through one gather.
_MAX_SLICE_RUNS = 256


@dataclass(frozen=True)
class Version:
    store: Store = field(repr=False)
    id: str
    manifest: dict[str, Any] = field(repr=False)
    known_names: tuple[str, ...] | None = field(default=None, repr=False, compare=False)
    """The names as read with the version (``Store.list_versions``); None reads ``refs/``."""

    @property
    def name(self) -> str | None:
        """The first name given to this version (``v3``), if any."""
        names = self.names
        return names[0] if names else None

    @property
    def names(self) -> list[str]:
        if self.known_names is not None:
            return list(self.known_names)
        return self.store.names_of(self.id)

    @property
    def parents(self) -> list[str]:
        return list(self.manifest.get("parents", []))

    @property
    def task(self) -> str | None:
        return self.manifest.get("task")

    @property
    def spec(self) -> dict[str, Any]:
        return self.manifest["schema"]

    @property
    def folder(self):
        return self.store.root / "versions" / self.id

    def episodes(self) -> pa.Table:
        """One row per episode, in the order they came in."""
        return self._episodes

    @cached_property
    def _episodes(self) -> pa.Table:
        return pq.read_table(self.folder / "episodes.parquet")

    def __len__(self) -> int:
        return int(self.manifest["episodes"])

    def columns(self) -> list[str]:
        """Step columns ``to_numpy`` accepts: obs (or obs.<key>), action, reward, flags, extras."""
        obs = self.spec["obs"]
        names = ["obs"] + [f"obs.{k}" for k in obs.get("fields", {})]
        return names + ["action", "reward", "terminated", "truncated", *self.spec["extra"]]

    def _column_spec(self, column: str) -> dict[str, Any]:
        if column.startswith("obs."):
            return self.spec["obs"]["fields"][column[4:]]
        if column in ("action", "obs"):
            return self.spec[column]
        if column in self.spec["extra"]:
            return self.spec["extra"][column]
        return {"shape": []}

    def to_numpy(self, columns: list[str]) -> dict[str, np.ndarray]:
        """All steps of the version in episode order, one contiguous array per column.

        ``obs`` of a dict observation gives one array per key (``obs.observation``, …). Reads the
        segments' memory-mapped Arrow copies; no Python loop runs over episodes.
        """
        wanted = self._expand(columns)
        eps = self.episodes().select(["segment", "row_start", "length"])
        segment = eps.column("segment").to_numpy(zero_copy_only=False)
        src = eps.column("row_start").to_numpy()
        lengths = eps.column("length").to_numpy()
        dst = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        total = int(lengths.sum())
        out: dict[str, np.ndarray] = {}
        for seg in dict.fromkeys(segment):
            table = self.store.segment_table(seg)
            mine = segment == seg
            runs = _runs(src[mine], dst[mine], lengths[mine])
            for col in wanted:
                values = _column(table, col, self._column_spec(col))
                if col not in out:
                    out[col] = np.empty((total, *values.shape[1:]), dtype=values.dtype)
                _copy_runs(values, out[col], runs)
        return out

    def _expand(self, columns: list[str]) -> list[str]:
        known = self.columns()
        out: list[str] = []
        for c in columns:
            if c not in known:
                raise InvalidData(f"unknown step column {c!r}; this version has {', '.join(known)}")
            if c == "obs" and "fields" in self.spec["obs"]:
                out += [f"obs.{k}" for k in self.spec["obs"]["fields"]]
            else:
                out.append(c)
        return out


def _column(table: pa.Table, col: str, spec: dict[str, Any]) -> np.ndarray:
    if col.startswith("obs."):
        obs = table.column("obs")
        arr = (obs.chunk(0) if obs.num_chunks == 1 else obs.combine_chunks()).field(col[4:])
    else:
        arr = table.column(col)
    return column_to_numpy(arr, spec)


def _runs(src: np.ndarray, dst: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Merge episodes that are contiguous both in the segment and in the output: (k, 3) rows of
    (src_start, dst_start, length)."""
    if len(src) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    joined = (src[1:] == src[:-1] + lengths[:-1]) & (dst[1:] == dst[:-1] + lengths[:-1])
    starts = np.flatnonzero(np.concatenate([[True], ~joined]))
    run_len = np.add.reduceat(lengths, starts)
    return np.stack([src[starts], dst[starts], run_len], axis=1).astype(np.int64)


def _copy_runs(values: np.ndarray, out: np.ndarray, runs: np.ndarray) -> None:
    if len(runs) <= _MAX_SLICE_RUNS:
        for s, d, n in runs:
            out[d : d + n] = values[s : s + n]
        return
    lengths = runs[:, 2]
    offsets = np.repeat(runs[:, 0] - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    within = np.arange(int(lengths.sum()))
    dst_offsets = np.repeat(runs[:, 1] - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    out[within + dst_offsets] = values[within + offsets]
