"""A version: an immutable episodes table over segments, and the loader that trainers use."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from irpo_data.base.errors import InvalidData
from irpo_data.base.lazy import LazyModule
from irpo_data.core.segments import FileChecks, Segments, corrupted
from irpo_data.task.card import TaskCard, load_task

if TYPE_CHECKING:
    from irpo_data.core.episode import Episode

episode = LazyModule("irpo_data.core.episode")  # these two load numpy and pyarrow
schema = LazyModule("irpo_data.core.schema")
np = LazyModule("numpy")
pa = LazyModule("pyarrow")
pc = LazyModule("pyarrow.compute")
pq = LazyModule("pyarrow.parquet")


class VersionSource(Protocol):
    """What a version reads through: the store that holds it
    (:class:`irpo_data.core.store.StoreCore`), seen from below."""

    root: Path
    checks: FileChecks
    segments: Segments

    def names_of(self, version_id: str) -> list[str]: ...

    def segment_path(self, segment: str) -> Path: ...

    def segment_users(self, segment: str) -> list[str]: ...

    def segment_table(self, segment: str) -> pa.Table: ...

# Runs of contiguous rows up to this many are copied slice by slice; more go through one gather.
_MAX_SLICE_RUNS = 256


@dataclass(frozen=True)
class Version:
    store: VersionSource = field(repr=False)
    id: str
    manifest: dict[str, Any] = field(repr=False)
    known_names: tuple[str, ...] | None = field(default=None, repr=False, compare=False)
    """The names as read with the version; None reads ``refs/``."""
    reused: bool = field(default=False, repr=False, compare=False)
    """True when a commit found this content already in the store and wrote nothing."""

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
    def label(self) -> str:
        """Its first name, else its short id: how messages name it."""
        return self.name or self.id[:12]

    @property
    def parents(self) -> list[str]:
        return list(self.manifest.get("parents", []))

    @property
    def task(self) -> str | None:
        return self.manifest.get("task")

    @property
    def card(self) -> TaskCard | None:
        """The task card of its task (goal grid, default f), or None for a version without one."""
        return load_task(self.task) if self.task else None

    @property
    def spec(self) -> dict[str, Any]:
        return self.manifest["schema"]

    @property
    def folder(self) -> Path:
        return self.store.root / "versions" / self.id

    def _users(self) -> list[str]:
        return self.names or [self.id[:12]]

    def check_files_present(self) -> None:
        """Raise :class:`Corrupted` if a file of the version is missing, is not a plain file of
        the store, or changed since it last matched its checksum (a ``stat`` each; a file never
        checked yet is hashed when it is read, not here)."""
        files = [(self.folder / "episodes.parquet", self.manifest["files"]["episodes.parquet"],
                  self._users)]
        files += [(self.store.segment_path(s), s, lambda s=s: self.store.segment_users(s))
                  for s in self.manifest["segments"]]
        for path, sha, users in files:
            why = self.store.checks.problem(path, sha, known_only=True)
            if why is not None:
                raise corrupted(self.store.checks.rel(path), why, users())

    def check_files(self) -> None:
        """Raise :class:`Corrupted` unless every file of the version has its pinned checksum
        (hashing only the files whose stamp changed since their last check). Reads no table:
        :meth:`episodes` checks that its file names only the manifest's segments."""
        self.episodes_file()
        for s in self.manifest["segments"]:
            self.store.segments.verified(s)

    def episodes(self) -> pa.Table:
        """One row per episode, in the order they came in (checked against the manifest)."""
        return self._episodes

    def episodes_file(self) -> Path:
        """The Parquet file of :meth:`episodes`, checked against its checksum."""
        path = self.folder / "episodes.parquet"
        self.store.checks.require(path, self.manifest["files"]["episodes.parquet"], self._users)
        return path

    @cached_property
    def _episodes(self) -> pa.Table:
        path = self.episodes_file()
        table = pq.ParquetFile(path).read()  # read_table would load pyarrow.dataset (~0.1 s)
        named = set(pc.unique(table.column("segment")).to_pylist())
        if not named <= set(self.manifest["segments"]):
            raise corrupted(self.store.checks.rel(path), "it names segments its manifest does not",
                            self._users())
        return table

    def final_obs(self) -> np.ndarray | dict[str, np.ndarray]:
        """Observation T of every episode (an episode of T actions has T + 1 observations), as
        one (N, *shape) array, or one per key of a dict observation."""
        col = self.episodes().column("final_obs").combine_chunks()
        spec = self.spec["obs"]
        if "fields" in spec:
            return {k: schema.column_to_numpy(col.field(k), s) for k, s in spec["fields"].items()}
        return schema.column_to_numpy(col, spec)

    def info0(self) -> dict[str, np.ndarray] | None:
        """The reset infos (step 0) of every episode, per ``infos_<key>`` column (N, *shape),
        where the source had them (Minari); else None."""
        eps = self.episodes()
        if "info0" not in eps.column_names:
            return None
        col = eps.column("info0").combine_chunks()
        return {f.name: schema.column_to_numpy(col.field(f.name), self.spec["extra"][f.name])
                for f in col.type}

    def episode_meta(self) -> list[dict[str, Any] | None]:
        """Each episode's metadata as its source kept it (Minari: seed, options), or None."""
        from irpo_data.base.fsutil import parse_json

        eps = self.episodes()
        if "episode_meta" not in eps.column_names:
            return [None] * eps.num_rows
        return [None if m is None else parse_json(m) for m in eps.column("episode_meta")
                .to_pylist()]

    def iter_episodes(self, columns: Sequence[str] | None = None) -> Iterator[Episode]:
        """Each episode in order as an :class:`Episode`: T + 1 observations (the final one
        included), T actions, rewards and flags, and its extra step columns. The arrays are
        views of one :meth:`to_numpy` read."""
        extra = list(self.spec["extra"]) if columns is None else list(columns)
        steps = self.to_numpy(["obs", "action", "reward", "terminated", "truncated", *extra])
        final = self.final_obs()
        eps = self.episodes()
        lengths = eps.column("length").to_numpy()
        success = eps.column("success").to_numpy(zero_copy_only=False)
        goals = eps.column("goal").to_pylist()
        keys = list(self.spec["obs"].get("fields", {}))
        action_keys = list(self.spec["action"].get("fields", {}))
        info0, meta = self.info0(), self.episode_meta()
        ends = np.cumsum(lengths)
        for i, (end, n) in enumerate(zip(ends, lengths, strict=True)):
            s = slice(int(end - n), int(end))
            if keys:
                obs = {k: np.concatenate([steps[f"obs.{k}"][s], final[k][i : i + 1]])
                       for k in keys}
            else:
                obs = np.concatenate([steps["obs"][s], final[i : i + 1]])
            action = ({k: steps[f"action.{k}"][s] for k in action_keys} if action_keys
                      else steps["action"][s])
            yield episode.Episode(
                obs=obs, action=action, reward=steps["reward"][s],
                terminated=steps["terminated"][s], truncated=steps["truncated"][s],
                success=bool(success[i]),
                goal=None if goals[i] is None else np.asarray(goals[i]),
                extra={c: steps[c][s] for c in extra},
                info0=None if info0 is None else {k: v[i] for k, v in info0.items()},
                meta=meta[i],
            )

    def __len__(self) -> int:
        """The number of episodes."""
        return int(self.manifest["episodes"])

    def to_pandas(self, steps: bool = False):
        """The version as a ``pandas.DataFrame``: one row per episode (:meth:`episodes`: length,
        return, success, goal, goal_key, source, …), or with ``steps`` one row per step in
        episode order (``episode_uid``, ``t``, ``obs``, ``action``, ``reward``, the flags and
        the extra columns; an array-valued column holds one numpy array per row). Needs pandas
        (``pip install pandas``)."""
        try:
            import pandas  # noqa: F401
        except ImportError:
            raise InvalidData("Version.to_pandas needs pandas: pip install pandas") from None
        return (self._steps_table() if steps else self.episodes()).to_pandas()

    def _steps_table(self) -> pa.Table:
        """Every step of the version in episode order, as its segments store them."""
        eps = self.episodes().select(["segment", "row_start", "length"]).to_pylist()
        runs: list[list] = []  # [segment, start, length], contiguous episodes merged
        for e in eps:
            last = runs[-1] if runs else None
            if last and last[0] == e["segment"] and last[1] + last[2] == e["row_start"]:
                last[2] += e["length"]
            else:
                runs.append([e["segment"], e["row_start"], e["length"]])
        tables = {seg: self.store.segment_table(seg) for seg in dict.fromkeys(r[0] for r in runs)}
        if not runs:
            return next(iter(tables.values()), pa.table({})).slice(0, 0)
        return pa.concat_tables([tables[seg].slice(start, n) for seg, start, n in runs])

    def columns(self) -> list[str]:
        """Step columns ``to_numpy`` accepts: obs (or obs.<key>), action (or action.<key>),
        reward, flags, extras."""
        names = []
        for part in ("obs", "action"):
            names += [part] + [f"{part}.{k}" for k in self.spec[part].get("fields", {})]
        return names + ["reward", "terminated", "truncated", *self.spec["extra"]]

    def _column_spec(self, column: str) -> dict[str, Any]:
        part, dot, key = column.partition(".")
        if dot and part in ("obs", "action") and column not in self.spec["extra"]:
            return self.spec[part]["fields"][key]
        if column in ("action", "obs"):
            return self.spec[column]
        if column in self.spec["extra"]:
            return self.spec["extra"][column]
        return {"shape": []}

    def to_numpy(self, columns: list[str]) -> dict[str, np.ndarray]:
        """All steps of the version in episode order, one contiguous array per column.

        ``obs`` of a dict observation gives one array per key (``obs.observation``, …), and
        ``action`` of a dict action one per key (``action.<key>``). Reads the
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
            if c in ("obs", "action") and "fields" in self.spec[c]:
                out += [f"{c}.{k}" for k in self.spec[c]["fields"]]
            else:
                out.append(c)
        return out


def _column(table: pa.Table, col: str, spec: dict[str, Any]) -> np.ndarray:
    part, dot, key = col.partition(".")
    if dot and part in ("obs", "action") and col not in table.column_names:
        whole = table.column(part)
        arr = (whole.chunk(0) if whole.num_chunks == 1 else whole.combine_chunks()).field(key)
    else:
        arr = table.column(col)
    return schema.column_to_numpy(arr, spec)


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
