"""Incoming episodes -> one segment table of steps and the episodes table that points at it.

Metrics are computed here, once: length, return, success, smoothness, goal and goal_key.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from irpo_data.base.errors import InvalidData
from irpo_data.core.episode import Episode
from irpo_data.core.schema import (
    EPISODE_FIELDS,
    action_array,
    check_finite,
    check_same_spec,
    episode_uid,
    fixed_list,
    leaf_array,
    leaves,
    normalise,
    obs_array,
)
from irpo_data.task.card import TaskCard
from irpo_data.task.indicators import smoothness


@dataclass
class Prepared:
    """What :meth:`Store.ingest` writes: the steps, the episode rows (``segment`` still empty)
    and the step schema for the manifest."""

    steps: pa.Table
    episodes: pa.Table
    spec: dict[str, Any]


def prepare(
    episodes: Sequence[Episode],
    task: TaskCard | None,
    source: str,
    allow_nan: bool = False,
) -> Prepared:
    """Validate every episode, then lay them out as Arrow tables. Nothing is written here."""
    if len(episodes) == 0:
        raise InvalidData("empty dataset: there are no episodes to import")
    eps = [normalise(ep, i) for i, ep in enumerate(episodes)]
    spec = check_same_spec(eps)
    if not allow_nan:
        for i, ep in enumerate(eps):
            check_finite(ep, i)
    goals = _goals(eps, task)
    goal_key = None
    if task is not None and task.grid is not None and goals is not None:
        task.grid.check(goals, what="goal of episode")
        goal_key = task.grid.goal_key(goals)
    uids = [episode_uid(ep) for ep in eps]
    steps = _steps_table(eps, uids)
    rows = _episode_rows(eps, uids, goals, goal_key, source)
    return Prepared(steps, rows, spec)


def _goals(eps: list[Episode], task: TaskCard | None) -> np.ndarray | None:
    """The goal of each episode: ``Episode.goal``, else the task's goal field at step 0."""
    field = task.goal_field if task is not None else None
    out = []
    for i, ep in enumerate(eps):
        if ep.goal is not None:
            out.append(ep.goal)
        elif field and isinstance(ep.obs, dict) and field in ep.obs:
            out.append(np.asarray(ep.obs[field][0], np.float64).reshape(-1))
        elif field and task is not None and task.grid is not None:
            raise InvalidData(
                f"episode {i} has no goal: task {task.name!r} reads it from obs[{field!r}], "
                "which the data does not have"
            )
        else:
            return None
    return np.stack(out)


def _steps_table(eps: list[Episode], uids: list[str]) -> pa.Table:
    lengths = np.array([ep.length for ep in eps])

    def cat(get) -> np.ndarray:
        return np.concatenate([get(ep) for ep in eps])

    if isinstance(eps[0].obs, dict):
        obs = {k: cat(lambda ep, k=k: ep.obs[k][:-1]) for k in eps[0].obs}
    else:
        obs = cat(lambda ep: ep.obs[:-1])
    if isinstance(eps[0].action, dict):
        action = {k: cat(lambda ep, k=k: ep.action[k]) for k in eps[0].action}
    else:
        action = cat(lambda ep: ep.action)
    cols: dict[str, pa.Array] = {
        "episode_uid": pa.DictionaryArray.from_arrays(
            pa.array(np.repeat(np.arange(len(eps), dtype=np.int32), lengths)), pa.array(uids)
        ),  # dictionary-encoded: one string per episode, not per step
        "t": pa.array(np.concatenate([np.arange(n, dtype=np.int32) for n in lengths])),
        "obs": obs_array(obs),
        "action": action_array(action),
        "reward": pa.array(cat(lambda ep: ep.reward)),
        "terminated": pa.array(cat(lambda ep: ep.terminated)),
        "truncated": pa.array(cat(lambda ep: ep.truncated)),
    }
    for k in dict.fromkeys(k for ep in eps for k in ep.extra):  # the first episode's order
        if all(k in ep.extra for ep in eps):
            a = cat(lambda ep, k=k: ep.extra[k])
            cols[k] = fixed_list(a) if a.ndim > 1 else pa.array(a)
        else:
            cols[k] = _with_nulls([ep.extra.get(k) for ep in eps], [ep.length for ep in eps])
    return pa.table(cols)


def _column_of(a: np.ndarray) -> pa.Array:
    return fixed_list(a) if a.ndim > 1 else pa.array(a)


def _with_nulls(parts: list[np.ndarray | None], lengths: list[int],
                column=_column_of) -> pa.Array:
    """One column of the episodes' ``parts`` (``column`` makes each), ``lengths`` rows each; a
    missing part (None: the episode lacks the column) as nulls of the others' type."""
    kind = column(next(np.asarray(p) for p in parts if p is not None)).type
    return pa.concat_arrays([pa.nulls(n, kind) if p is None else column(np.asarray(p))
                             for p, n in zip(parts, lengths, strict=True)])


def _episode_rows(
    eps: list[Episode],
    uids: list[str],
    goals: np.ndarray | None,
    goal_key: np.ndarray | None,
    source: str,
) -> pa.Table:
    lengths = np.array([ep.length for ep in eps], dtype=np.int64)
    n = len(eps)
    success = [bool(ep.terminated[-1]) if ep.success is None else bool(ep.success) for ep in eps]
    cols = {
        "episode_uid": uids,
        "segment": [""] * n,
        "row_start": np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        "length": lengths,
        "goal": [None] * n if goals is None else list(goals),
        "goal_key": [None] * n if goal_key is None else goal_key,
        "return": np.array([float(np.sum(ep.reward, dtype=np.float64)) for ep in eps]),
        "success": success,
        "smoothness": np.array([_smoothness(ep.action) for ep in eps]),
        "source": [source] * n,
    }
    table = pa.table(
        {f.name: pa.array(cols[f.name], type=f.type) for f in EPISODE_FIELDS}
    )
    final = obs_array(
        {k: _last_rows([ep.obs[k] for ep in eps]) for k in eps[0].obs}
        if isinstance(eps[0].obs, dict)
        else _last_rows([ep.obs for ep in eps])
    )
    table = table.append_column("final_obs", final)
    if any(ep.info0 for ep in eps):
        keys = sorted({k for ep in eps for k in ep.info0 or {}})
        if all(sorted(ep.info0 or {}) == keys for ep in eps):
            table = table.append_column("info0", obs_array(
                {k: np.stack([np.asarray(ep.info0[k]).reshape(-1) for ep in eps]) for k in keys}))
        else:  # a key some episodes lack: null there, as their steps are
            table = table.append_column("info0", pa.StructArray.from_arrays(
                [_with_nulls([None if k not in (ep.info0 or {}) else
                              np.stack([np.asarray(ep.info0[k]).reshape(-1)]) for ep in eps],
                             [1] * n, leaf_array) for k in keys], names=keys))
    if any(ep.meta for ep in eps):
        table = table.append_column("episode_meta", pa.array(
            [json.dumps(plain(ep.meta), sort_keys=True) if ep.meta else None
             for ep in eps], pa.string()))
    return table


def _last_rows(arrays: list[np.ndarray]) -> np.ndarray:
    """The last row of each array, stacked; object arrays (strings, frames) stay object."""
    if arrays[0].dtype == object:
        out = np.empty(len(arrays), dtype=object)
        out[:] = [a[-1] for a in arrays]
        return out
    return np.stack([a[-1] for a in arrays])


def _smoothness(action: np.ndarray | dict[str, np.ndarray]) -> float:
    """Smoothness of the numeric part of an action (a dict's numeric leaves side by side);
    NaN for an action with none (a Text)."""
    numeric = [a.reshape(len(a), -1) for a in leaves(action) if a.dtype != object]
    if not numeric:
        return float("nan")
    return smoothness(numeric[0] if len(numeric) == 1 else np.concatenate(numeric, axis=1))


def plain(value: Any) -> Any:
    """numpy values (arrays, scalars), in dicts and lists too, as plain JSON-able ones."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
