"""A version as two plain Parquet files, and back.

::

    <folder>/
      steps.parquet      every step in episode order: episode_index, episode_uid, t, obs, action,
                         reward, terminated, truncated, <extra> (obs a fixed_size_list, or a
                         struct of them for a dict observation, exactly as the store keeps it)
      episodes.parquet   one row per episode: episode_index, episode_uid, row_start (its first
                         row in steps.parquet), length, goal, goal_key, return, success,
                         smoothness, source, final_obs (observation T), <user columns>

Both are readable by pyarrow and DuckDB alone (``SELECT * FROM 'folder/steps.parquet'``); the
store's step schema (shapes and dtypes) rides along in the Parquet schema metadata under
``irpo_data`` so that :func:`import_parquet` gives back the same arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData
from irpo_data.core.episode import Episode
from irpo_data.core.schema import column_to_numpy
from irpo_data.interop.bounds import check_unpacked
from irpo_data.task.card import list_tasks

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

STEPS = "steps.parquet"
EPISODES = "episodes.parquet"
META_KEY = b"irpo_data"
_NOT_EXTRA = ("episode_index", "episode_uid", "t", "obs", "action", "reward", "terminated",
              "truncated")


# -- export --------------------------------------------------------------------------------------


def _steps_in_order(version: Version) -> pa.Table:
    """The version's steps in episode order: one ``take`` per run of episodes that share a
    segment, so a version over one segment costs one gather."""
    eps = version.episodes()
    segment = eps.column("segment").to_numpy(zero_copy_only=False)
    start = eps.column("row_start").to_numpy()
    length = eps.column("length").to_numpy()
    cut = np.flatnonzero(segment[1:] != segment[:-1]) + 1
    pieces = []
    for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(eps)], strict=True):
        n = length[lo:hi]
        first = np.repeat(start[lo:hi] - np.r_[0, np.cumsum(n)[:-1]], n)
        rows = first + np.arange(int(n.sum()))
        pieces.append(version.store.segment_table(str(segment[lo])).take(pa.array(rows)))
    steps = pa.concat_tables(pieces, promote_options="default")
    index = np.repeat(np.arange(len(eps), dtype=np.int64), length)
    return steps.add_column(0, "episode_index", pa.array(index))


def _episodes_out(version: Version) -> pa.Table:
    eps = version.episodes()
    length = eps.column("length").to_numpy()
    rows = np.r_[0, np.cumsum(length)[:-1]].astype(np.int64)
    eps = eps.drop_columns(["segment"])
    eps = eps.set_column(eps.schema.get_field_index("row_start"), "row_start", pa.array(rows))
    return eps.add_column(0, "episode_index", pa.array(np.arange(len(eps), dtype=np.int64)))


def export_parquet(version: Version, folder: str | os.PathLike,
                   overwrite: bool = False) -> list[Path]:
    """Write ``version`` as ``steps.parquet`` and ``episodes.parquet`` in ``folder`` and return
    the two paths. A new or empty folder is written whole: staged beside it and renamed into
    place once both files are (a killed export leaves only a hidden staging folder, removed by
    the next export there). A non-empty one is refused unless ``overwrite``; then only the two
    files are replaced (:class:`irpo_data.base.outputs.OutputFolder`)."""
    from irpo_data.base.outputs import OutputFolder

    out = OutputFolder(folder, "parquet export", overwrite=overwrite, reuse=False)
    out.check((STEPS, EPISODES))
    tables = ((STEPS, _steps_in_order(version)), (EPISODES, _episodes_out(version)))
    meta = {META_KEY: json.dumps({"version": version.id, "name": version.name,
                                  "task": version.task, "spec": version.spec}).encode()}
    with out:  # made once the version has read back whole
        for fname, table in tables:
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
            out.write(fname, lambda tmp, table=table: pq.write_table(table, tmp,
                                                                     compression="zstd"))
    return [out.path / fname for fname, _ in tables]


# -- import --------------------------------------------------------------------------------------


def _infer_spec(column: pa.ChunkedArray | pa.Array) -> dict[str, Any]:
    """Shape and dtype of a column written by someone else (no irpo_data metadata): a struct's
    fields, a fixed-size list's size, or the common length of a list column (what DuckDB and
    pandas write for arrays; lists of other lengths are refused, naming them)."""
    import pyarrow.compute as pc

    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    kind = column.type
    if pa.types.is_struct(kind):
        return {"fields": {f.name: _infer_spec(column.field(f.name)) for f in kind}}
    if pa.types.is_fixed_size_list(kind):
        return {"shape": [kind.list_size],
                "dtype": str(np.dtype(kind.value_type.to_pandas_dtype()))}
    if pa.types.is_list(kind) or pa.types.is_large_list(kind):
        lengths = set(pc.list_value_length(column).drop_null().to_pylist())
        if len(lengths) > 1:
            raise InvalidData(f"a list column holds lists of lengths {sorted(lengths)[:5]}; "
                              "an array column has one length")
        return {"shape": [lengths.pop() if lengths else 0],
                "dtype": str(np.dtype(kind.value_type.to_pandas_dtype()))}
    return {"shape": [], "dtype": str(np.dtype(kind.to_pandas_dtype()))}


_WIDTH = {"BOOLEAN": 1, "INT32": 4, "INT64": 8, "INT96": 12, "FLOAT": 4, "DOUBLE": 8}
"""Bytes per value once decoded, by Parquet physical type (booleans as numpy holds them)."""


def unpacked_bytes(path: Path) -> int:
    """What a Parquet file's columns take decoded, from its footer alone: per column chunk, its
    values times their width (run-length and dictionary encodings store a run of a million
    equal values in a few bytes, and zstd shrinks those again), or its uncompressed size where
    that is larger (strings and binaries)."""
    meta = pq.read_metadata(path)
    total = 0
    for g in range(meta.num_row_groups):
        group = meta.row_group(g)
        for c in range(group.num_columns):
            chunk = group.column(c)
            width = _WIDTH.get(chunk.physical_type)
            if width is None:  # strings, binaries: an offset each, and their longest value
                width = 4 + _longest(chunk)  # each time (a dictionary repeats one a million
            total += max(chunk.num_values * width, chunk.total_uncompressed_size)  # times)
    return total


def _longest(chunk: Any) -> int:
    """The longest value of a string or binary column chunk, from its statistics (0 where it
    has none: its uncompressed size then bounds it)."""
    stats = chunk.statistics if chunk.is_stats_set else None
    if stats is None or not stats.has_min_max:
        return 0
    return max(len(stats.min), len(stats.max)) if isinstance(stats.max, str | bytes) else 0


def _read(folder: Path) -> tuple[pa.Table, pa.Table, dict[str, Any]]:
    paths = [folder / STEPS, folder / EPISODES]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise InvalidData(
            f"{folder} has no {' or '.join(missing)}; pass a folder written by export parquet"
        )
    try:
        check_unpacked(sum(unpacked_bytes(p) for p in paths), f"{folder}")
        steps, eps = (pq.read_table(p) for p in paths)
    except (pa.ArrowInvalid, OSError) as e:
        raise InvalidData(f"{folder}: not readable Parquet ({e})") from None
    need = [c for c in _NOT_EXTRA if c not in ("episode_uid", "t") and c not in steps.column_names]
    need += [f"episodes.{c}" for c in ("length", "final_obs") if c not in eps.column_names]
    if need:
        raise InvalidData(
            f"{folder} lacks columns {', '.join(need)}; it is not an irpo-data export"
        )
    raw = (steps.schema.metadata or {}).get(META_KEY)
    try:
        meta = fsutil.parse_json(raw) if raw else {}
    except (ValueError, UnicodeDecodeError):
        raise InvalidData(f"{folder / STEPS}: its irpo_data metadata is not JSON; the file was "
                          "edited after export") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("spec", {}), dict):
        raise InvalidData(f"{folder / STEPS}: its irpo_data metadata is not an object with a "
                          "spec; the file was edited after export")
    if "spec" in meta:
        declared = set(meta["spec"].get("extra", {}))
        present = {c for c in steps.column_names if c not in _NOT_EXTRA}
        if declared != present:
            extra = sorted(present - declared) or sorted(declared - present)
            raise InvalidData(f"{folder / STEPS}: step columns {', '.join(extra)} differ from "
                              "those its metadata declares; re-export the version, or drop the "
                              "irpo_data metadata to import every column as it is")
    if "spec" not in meta:
        meta["spec"] = {
            "obs": _infer_spec(steps.column("obs")),
            "action": _infer_spec(steps.column("action")),
            "extra": {c: _infer_spec(steps.column(c)) for c in steps.column_names
                      if c not in _NOT_EXTRA},
        }
    return steps, eps, meta


def _obs(col: pa.ChunkedArray | pa.Array, spec: dict[str, Any]):
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if "fields" in spec:
        return {k: column_to_numpy(col.field(k), s) for k, s in spec["fields"].items()}
    return column_to_numpy(col, spec)


def _episodes_from(steps: pa.Table, eps: pa.Table, spec: dict[str, Any], where: Path
                   ) -> list[Episode]:
    index = steps.column("episode_index").to_numpy(zero_copy_only=False)
    lengths = eps.column("length").to_numpy(zero_copy_only=False)
    if index.dtype.kind not in "iu" or lengths.dtype.kind not in "iu":
        raise InvalidData(f"{where}: episode_index and length must be integer columns")
    if (index < 0).any() or (lengths < 0).any():
        raise InvalidData(f"{where}: a negative episode_index or length; re-export the version")
    if len(index) and int(index.max()) >= len(eps):  # before bincount allocates max + 1 counts
        raise InvalidData(f"{where}: steps.parquet's episode_index reaches {int(index.max())}, "
                          f"but episodes.parquet has {len(eps)} episodes; re-export the version")
    _check_columns(steps, eps, where)
    counts = np.bincount(index, minlength=len(eps)) if len(index) else np.zeros(len(eps), int)
    if (np.diff(index) < 0).any() or len(counts) != len(eps) or (counts != lengths).any():
        raise InvalidData(
            f"{where}: steps.parquet's episode_index does not match episodes.parquet's lengths "
            "(steps must be in episode order); re-export the version"
        )
    def convert(table_name: str, column: str, make):
        try:
            return make()
        except (ValueError, TypeError, KeyError, IndexError, AttributeError,
                pa.ArrowException) as e:
            why = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
            raise InvalidData(f"{where}: {table_name}'s column {column} does not hold what its "
                              f"metadata declares ({why})") from None

    obs = convert("steps", "obs", lambda: _obs(steps.column("obs"), spec["obs"]))
    final = convert("episodes", "final_obs", lambda: _obs(eps.column("final_obs"), spec["obs"]))
    action = convert("steps", "action", lambda: _obs(steps.column("action"), spec["action"]))
    reward = convert("steps", "reward",
                     lambda: column_to_numpy(steps.column("reward"), {"shape": []}))
    term = steps.column("terminated").to_numpy(zero_copy_only=False).astype(bool)
    trunc = steps.column("truncated").to_numpy(zero_copy_only=False).astype(bool)
    extra = {k: convert("steps", k, lambda k=k, s=s: column_to_numpy(steps.column(k), s))
             for k, s in spec.get("extra", {}).items()}
    for part, shape in (("obs", None), ("action", spec["action"].get("shape"))):
        arrays = obs if part == "obs" else action if isinstance(action, dict) else {"": action}
        if shape is not None and any(a.shape[1:] != tuple(shape) for a in arrays.values()):
            raise InvalidData(f"{where}: steps's column {part} has shape "
                              f"{next(iter(arrays.values())).shape[1:]}, its metadata declares "
                              f"{tuple(shape)}")
    goals = eps.column("goal").to_pylist() if "goal" in eps.column_names else [None] * len(eps)
    success = (eps.column("success").to_pylist() if "success" in eps.column_names
               else [None] * len(eps))
    info0 = None
    if "info0" in eps.column_names:
        col = eps.column("info0").combine_chunks()
        info0 = {f.name: column_to_numpy(col.field(f.name), spec["extra"][f.name])
                 for f in col.type if f.name in spec.get("extra", {})}
    metas = ([_episode_meta(m, i, where) for i, m in
              enumerate(eps.column("episode_meta").to_pylist())]
             if "episode_meta" in eps.column_names else [None] * len(eps))
    out = []
    ends = np.cumsum(lengths)
    for i, (end, n) in enumerate(zip(ends.tolist(), lengths.tolist(), strict=True)):
        s = slice(end - n, end)
        if isinstance(obs, dict):
            ep_obs = {k: np.concatenate([v[s], final[k][i : i + 1]]) for k, v in obs.items()}
        else:
            ep_obs = np.concatenate([obs[s], final[i : i + 1]])
        out.append(Episode(
            obs=ep_obs, reward=reward[s], terminated=term[s],
            action={k: v[s] for k, v in action.items()} if isinstance(action, dict) else action[s],
            truncated=trunc[s], success=success[i],
            goal=None if goals[i] is None else np.asarray(goals[i], np.float64),
            extra={k: v[s] for k, v in extra.items()},
            info0=None if info0 is None else {k: v[i] for k, v in info0.items()},
            meta=metas[i],
        ))
    return out


def _check_columns(steps: pa.Table, eps: pa.Table, where: Path) -> None:
    """Nulls and kinds, column by column, before anything is converted: no null in a column an
    episode needs (nor inside a list of one), and flags that are booleans (or 0/1 integers),
    never coerced from strings or nulls."""
    needed = [("steps", steps, c) for c in ("obs", "action", "reward", "terminated", "truncated")]
    needed += [("episodes", eps, c) for c in ("length", "final_obs")]
    for table_name, table, column in needed:
        if _nulls(table.column(column)):
            raise InvalidData(f"{where}: {table_name}'s column {column} has null entries; an "
                              "episode's steps must be whole")
    reward = steps.schema.field("reward").type
    if not (pa.types.is_integer(reward) or pa.types.is_floating(reward)):
        raise InvalidData(f"{where}: steps's column reward is {reward}, not numbers; refused "
                          "rather than converted")
    for column in ("terminated", "truncated"):
        kind = steps.schema.field(column).type
        if pa.types.is_boolean(kind):
            continue
        values = steps.column(column).to_numpy(zero_copy_only=False)
        if not pa.types.is_integer(kind) or not np.isin(values, (0, 1)).all():
            raise InvalidData(f"{where}: steps's column {column} is {kind}, not booleans (or 0/1 "
                              "integers); refused rather than guessed")


def _nulls(column: pa.ChunkedArray) -> bool:
    """Whether ``column`` has a null, at its top level or inside its lists and structs."""
    import pyarrow.compute as pc

    for chunk in column.chunks:
        if chunk.null_count:
            return True
        kind = chunk.type
        if pa.types.is_struct(kind):
            if any(_nulls(pa.chunked_array([chunk.field(i)])) for i in range(kind.num_fields)):
                return True
        elif pa.types.is_list(kind) or pa.types.is_large_list(kind) or \
                pa.types.is_fixed_size_list(kind):
            if _nulls(pa.chunked_array([pc.list_flatten(chunk)])):
                return True
    return False


def _episode_meta(raw: Any, i: int, where: Path) -> dict[str, Any] | None:
    """Episode ``i``'s ``episode_meta``: null, or a JSON object (bounded like every record)."""
    if raw is None:
        return None
    try:
        value = fsutil.parse_json(raw)
    except (ValueError, TypeError, UnicodeDecodeError):
        raise InvalidData(f"{where}: episode {i}'s episode_meta is not JSON") from None
    if not isinstance(value, dict):
        raise InvalidData(f"{where}: episode {i}'s episode_meta is a JSON "
                          f"{type(value).__name__}, not an object")
    return value


def folder_checksum(folder: Path) -> str:
    """sha256 over the two files of an exported folder: each file's name and content sha256."""
    h = hashlib.sha256()
    for fname in (STEPS, EPISODES):
        h.update(f"{fname}\0{fsutil.sha256_file(folder / fname)}\n".encode())
    return h.hexdigest()


def import_parquet(
    store: StoreCore,
    folder: str | os.PathLike,
    task: str | None = None,
    name: str | None = None,
    allow_nan: bool = False,
) -> Version:
    """Import a folder written by :func:`export_parquet` as one new version.

    ``task`` defaults to the exported version's task, where this store knows that card."""
    folder = Path(folder)
    fsutil.refuse_links(folder)
    steps, eps, meta = _read(folder)
    if task is None and meta.get("task") in list_tasks():
        task = meta["task"]
    episodes = _episodes_from(steps, eps, meta["spec"], folder)
    params = {"format": "parquet", "folder": str(folder.resolve()),
              "checksum": folder_checksum(folder),
              "exported_from": meta.get("version")}
    return store.ingest(episodes, task=task, op="import", params=params,
                        source=f"import:{folder.name}", name=name, allow_nan=allow_nan)
