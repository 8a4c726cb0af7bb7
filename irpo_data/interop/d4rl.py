"""D4RL's flat-array HDF5 files in.

A D4RL file holds one row per step, episodes back to back::

    observations       (N, d)    the observation the action was taken in
    actions            (N, a)
    rewards            (N,)
    terminals          (N,)      the episode ended in a terminal state at this step
    timeouts           (N,)      the episode was cut off at this step (absent in old v0 files)
    next_observations  (N, d)    optional: the observation after each step
    infos/goal         (N, g)    optional (antmaze): the goal being pursued
    infos/*            (N, ...)  optional: qpos, qvel, action_log_probs, …
    metadata/*                   optional: the generating policy's weights and settings

An episode ends at each step with ``terminals`` or ``timeouts`` set. The row after the end is
the first observation of the next episode (after a reset), never the episode's final
observation; that one is ``next_observations[end]`` where the file has it, else unknown: the
importer then repeats the last observation and says so in the manifest. A trajectory still
running at the end of the file is kept as a truncated episode.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData
from irpo_data.base.fsutil import sha256_file
from irpo_data.core.episode import Episode
from irpo_data.interop.bounds import check_unpacked

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

REQUIRED = ("observations", "actions", "rewards", "terminals")
CORE = (*REQUIRED, "timeouts", "next_observations")


def read_d4rl(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Every dataset of the file that is per-step, and why each other one was skipped.

    Hostile or malformed files are refused before anything is read into memory (one line,
    naming the dataset): data stored outside the file (external storage, virtual datasets,
    external links), sizes the file does not hold, and arrays of the wrong kind or shape."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InvalidData(f"{path} does not exist or is not a file; pass a D4RL .hdf5 file")
    if not h5py.is_hdf5(path):
        raise InvalidData(f"{path} is not an HDF5 file; pass a D4RL .hdf5 file")
    arrays: dict[str, np.ndarray] = {}
    skipped: dict[str, str] = {}
    try:
        with h5py.File(path, "r") as f:
            datasets = _datasets(f, path)
            missing = [k for k in REQUIRED if k not in datasets]
            if missing:
                raise InvalidData(
                    f"{path} is not a D4RL file: it has no {', '.join(missing)} "
                    f"(top-level keys: {', '.join(sorted(f.keys())) or 'none'})")
            n = datasets["observations"].shape[0] if datasets["observations"].shape else 0
            wanted = {}
            for name, dset in datasets.items():
                why = _skip_reason(name, dset, n)
                if why:
                    skipped[name] = why
                else:
                    wanted[name] = dset
            _check_sizes(path, wanted)
            arrays = {name: dset[()] for name, dset in wanted.items()}
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as e:  # a damaged file
        first = (str(e).splitlines() or [type(e).__name__])[0]
        raise InvalidData(f"{path} cannot be read as HDF5: {first}") from None
    lengths = {k: len(arrays[k]) for k in CORE if k in arrays}
    if len(set(lengths.values())) > 1:
        listed = ", ".join(f"{k} {v}" for k, v in lengths.items())
        raise InvalidData(f"{path}: arrays have different lengths ({listed}); the file is corrupt")
    if n == 0:
        raise InvalidData(f"{path} has no steps; there is nothing to import")
    for flag in ("terminals", "timeouts"):
        if flag in arrays:
            arrays[flag] = _flags(arrays[flag], flag, path)
    return arrays, skipped


def _datasets(f: Any, path: Path) -> dict[str, Any]:
    """Every dataset of the file by path, refusing links to other files, data stored outside
    the file and virtual datasets (any of them could read another file into the store)."""
    import h5py

    out: dict[str, Any] = {}

    def walk(group: Any, prefix: str) -> None:
        for key in group:
            name = f"{prefix}{key}"
            link = group.get(key, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                raise InvalidData(f"{path}: {name} links to another file ({link.filename}); "
                                  "refused: a D4RL file holds its own data")
            if isinstance(link, h5py.SoftLink):
                continue  # an alias of a dataset visited under its own name
            obj = group[key]
            if isinstance(obj, h5py.Group):
                walk(obj, name + "/")
            elif isinstance(obj, h5py.Dataset):
                if obj.external:
                    raise InvalidData(f"{path}: {name} is stored in another file "
                                      f"({obj.external[0][0]}); refused")
                if obj.is_virtual:
                    raise InvalidData(f"{path}: {name} is a virtual dataset (its data is in "
                                      "other files); refused")
                out[name] = obj

    walk(f, "")
    return out


def _skip_reason(name: str, dset: Any, n: int) -> str | None:
    """None for a dataset to import; else why it is left out. A core dataset of the wrong kind
    or shape is refused instead."""
    kind, shape = dset.dtype.kind, dset.shape
    if name in CORE:
        if kind not in "biuf":
            raise InvalidData(f"{name} holds {dset.dtype} data; a D4RL {name} is numeric")
        flat = name in ("rewards", "terminals", "timeouts")
        if not shape or (flat and (len(shape) > 2 or len(shape) == 2 and shape[1] != 1)) or (
                not flat and len(shape) != 2):  # lengths are compared once all are read
            want = "(N,)" if flat else "(N, d)"
            raise InvalidData(f"{name} has shape {shape}; a D4RL {name} is {want}")
        return None
    if not name.startswith("infos/"):
        return "not a step array (only infos/* are kept)"
    if shape[:1] != (n,):
        return f"shape {shape} is not per-step ({n} steps)"
    if kind not in "biuf":
        return f"dtype {dset.dtype} is not numeric"
    return None


def _check_sizes(path: Path, datasets: dict[str, Any]) -> None:
    """Refuse a dataset the file does not hold (declared larger than what is stored), and a
    file whose arrays unpack (gzip, chunks of fill values) to more than the import limit
    (:mod:`irpo_data.interop.bounds`), before any of it is read."""
    total = 0
    for name, dset in datasets.items():
        nbytes = int(np.prod(dset.shape, dtype=np.int64)) * dset.dtype.itemsize
        total += nbytes
        stored = dset.id.get_storage_size()
        if dset.chunks is None:
            if nbytes and stored < nbytes:
                raise InvalidData(f"{path}: {name} declares {dset.shape} ({nbytes:,} bytes) but "
                                  f"the file stores {stored:,} bytes of it; refused")
        else:
            want = int(np.prod([-(-s // c) for s, c in zip(dset.shape, dset.chunks,
                                                           strict=True)], dtype=np.int64))
            have = dset.id.get_num_chunks()
            if have < want:
                raise InvalidData(f"{path}: {name} declares {dset.shape} but the file stores "
                                  f"{have:,} of its {want:,} chunks; refused")
    check_unpacked(total, f"{path}: its arrays")


def _flags(values: np.ndarray, name: str, path: Path) -> np.ndarray:
    """``terminals``/``timeouts`` as bool: only bool or 0/1 integers are flags."""
    if values.dtype.kind == "b":
        return values
    if values.dtype.kind in "iu" and np.isin(values, (0, 1)).all():
        return values.astype(bool)
    odd = values[~np.isin(values, (0, 1))][:1] if values.dtype.kind in "iuf" else values[:1]
    raise InvalidData(f"{path}: {name} holds {values.dtype} values such as "
                      f"{odd.tolist()}; a flag is bool or 0/1")


def split_episodes(arrays: dict[str, np.ndarray]) -> tuple[list[Episode], dict[str, Any]]:
    """Cut the flat arrays into episodes at terminals | timeouts (slices, no per-step Python).

    Returns the episodes and what the manifest should say about how they were cut."""
    obs = arrays["observations"]
    n = len(obs)
    terminals = arrays["terminals"].astype(bool).reshape(n)
    timeouts = (arrays["timeouts"].astype(bool).reshape(n) if "timeouts" in arrays
                else np.zeros(n, bool))
    done = terminals | timeouts
    ends = np.flatnonzero(done) + 1
    unfinished = not done[-1]
    if unfinished:
        ends = np.append(ends, n)
    starts = np.concatenate([[0], ends[:-1]])
    nxt = arrays.get("next_observations")
    goal = arrays.get("infos/goal")
    goal_varies = 0
    extra_keys = [k for k in arrays if k.startswith("infos/") and k != "infos/goal"]
    if goal is not None:
        episode_of = np.repeat(np.arange(len(starts)), ends - starts)
        moved = (goal != goal[starts][episode_of]).reshape(n, -1).any(axis=1)
        goal_varies = int(np.count_nonzero(np.bincount(episode_of, moved)))
        if goal_varies:  # the episode's goal is its first one; keep the others as a column
            extra_keys.append("infos/goal")
    truncated = timeouts.copy()
    if unfinished:
        truncated[-1] = True
    episodes = []
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        final = nxt[e - 1 : e] if nxt is not None else obs[e - 1 : e]
        episodes.append(Episode(
            obs=np.concatenate([obs[s:e], final]),
            action=arrays["actions"][s:e],
            reward=arrays["rewards"][s:e].reshape(e - s),
            terminated=terminals[s:e],
            truncated=truncated[s:e],
            goal=None if goal is None else goal[s],
            extra={_column_name(k): arrays[k][s:e] for k in extra_keys},
        ))
    notes: dict[str, Any] = {
        "final_obs": "next_observations" if nxt is not None
        else "unavailable: the file has no next_observations, the last observation is repeated",
        "timeouts": "timeouts" in arrays,
        "unfinished_last_episode": "kept as truncated" if unfinished else None,
        "goal": "infos/goal at each episode's first step" if goal is not None else None,
    }
    if goal_varies:
        notes["goal_varies_within_episodes"] = f"{goal_varies} episodes; kept as infos_goal"
    notes["extra_columns"] = {_column_name(k): k for k in extra_keys}
    return episodes, notes


def _column_name(key: str) -> str:
    """``infos/qpos`` -> ``infos_qpos``: a step column name that SQL can use unquoted."""
    return key.replace("/", "_")


def import_d4rl(
    store: StoreCore,
    path: str | os.PathLike,
    task: str | None = None,
    name: str | None = None,
    allow_nan: bool = False,
) -> Version:
    """Import a D4RL HDF5 file as one new version (see the module docstring for the layout)."""
    path = Path(path)
    fsutil.refuse_links(path)
    arrays, skipped = read_d4rl(path)
    episodes, notes = split_episodes(arrays)
    params = {
        "format": "d4rl",
        "file": str(path.resolve()),
        "checksum": sha256_file(path),
        "steps": len(arrays["observations"]),
        **notes,
        "skipped": skipped,
    }
    return store.ingest(episodes, task=task, op="import", params=params,
                        source=f"import:{path.name}", name=name, allow_nan=allow_nan)
