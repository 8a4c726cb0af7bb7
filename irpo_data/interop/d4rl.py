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

from irpo_data.episode import Episode
from irpo_data.errors import InvalidData
from irpo_data.fsutil import sha256_file

if TYPE_CHECKING:
    from irpo_data.store import Store
    from irpo_data.version import Version

REQUIRED = ("observations", "actions", "rewards", "terminals")
CORE = (*REQUIRED, "timeouts", "next_observations")


def read_d4rl(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Every dataset of the file that is per-step, and why each other one was skipped."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InvalidData(f"{path} does not exist or is not a file; pass a D4RL .hdf5 file")
    if not h5py.is_hdf5(path):
        raise InvalidData(f"{path} is not an HDF5 file; pass a D4RL .hdf5 file")
    arrays: dict[str, np.ndarray] = {}
    skipped: dict[str, str] = {}
    with h5py.File(path, "r") as f:
        missing = [k for k in REQUIRED if not isinstance(f.get(k), h5py.Dataset)]
        if missing:
            raise InvalidData(
                f"{path} is not a D4RL file: it has no {', '.join(missing)} "
                f"(top-level keys: {', '.join(sorted(f.keys())) or 'none'})"
            )
        n = len(f["observations"])

        def visit(name: str, obj: Any) -> None:
            if not isinstance(obj, h5py.Dataset):
                return
            if name in CORE:
                arrays[name] = obj[()]
            elif not name.startswith("infos/"):
                skipped[name] = "not a step array (only infos/* are kept)"
            elif obj.shape[:1] != (n,):
                skipped[name] = f"shape {obj.shape} is not per-step ({n} steps)"
            elif obj.dtype.kind not in "biuf":
                skipped[name] = f"dtype {obj.dtype} is not numeric"
            else:
                arrays[name] = obj[()]

        f.visititems(visit)
    lengths = {k: len(arrays[k]) for k in CORE if k in arrays}
    if len(set(lengths.values())) > 1:
        listed = ", ".join(f"{k} {v}" for k, v in lengths.items())
        raise InvalidData(f"{path}: arrays have different lengths ({listed}); the file is corrupt")
    if n == 0:
        raise InvalidData(f"{path} has no steps; there is nothing to import")
    return arrays, skipped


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
    store: Store,
    path: str | os.PathLike,
    task: str | None = None,
    name: str | None = None,
    allow_nan: bool = False,
) -> Version:
    """Import a D4RL HDF5 file as one new version (see the module docstring for the layout)."""
    path = Path(path)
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
