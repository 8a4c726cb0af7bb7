"""Arrow schemas of steps and episodes, and validation of incoming episodes.

Steps (one segment file per ingest, rows in episode order)::

    episode_uid  string                 content hash of the episode's steps
    t            int32                  0 .. T-1
    obs          fixed_size_list<float> (a struct of them for a dict observation)
    action       fixed_size_list<float>
    reward       float32 | float64      the producer's dtype, so an export gives back the same bits
    terminated   bool
    truncated    bool
    <extra>      any per-step column the producer kept (a D4RL file's other infos/*)

Episodes (one table per version, one row per episode, in the order they came in)::

    episode_uid, segment, row_start, length, goal, goal_key, return, success, smoothness,
    source, final_obs

``final_obs`` is observation T (an episode of T actions has T + 1 observations); it is per-episode
data, so it lives with the episode row and a boost that copies rows copies no step data.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.core.episode import Episode

FLOAT_DTYPES = ("float32", "float64")
STEP_COLUMNS = ("obs", "action", "reward", "terminated", "truncated")

EPISODE_FIELDS = [
    pa.field("episode_uid", pa.string()),
    pa.field("segment", pa.string()),
    pa.field("row_start", pa.int64()),
    pa.field("length", pa.int64()),
    pa.field("goal", pa.list_(pa.float64())),
    pa.field("goal_key", pa.int64()),
    pa.field("return", pa.float64()),
    pa.field("success", pa.bool_()),
    pa.field("smoothness", pa.float64()),
    pa.field("source", pa.string()),
]


def array_spec(a: np.ndarray) -> dict[str, Any]:
    """Shape of one row and dtype: what two versions must share to be combined."""
    return {"shape": list(a.shape[1:]), "dtype": str(a.dtype)}


def obs_spec(obs: np.ndarray | dict[str, np.ndarray]) -> dict[str, Any]:
    if isinstance(obs, dict):
        return {"fields": {k: array_spec(v) for k, v in sorted(obs.items())}}
    return array_spec(obs)


def step_spec(ep: Episode) -> dict[str, Any]:
    """The schema of an episode's steps, as recorded in a version's manifest."""
    return {
        "obs": obs_spec(ep.obs),
        "action": array_spec(ep.action),
        "reward": {"shape": [], "dtype": str(ep.reward.dtype)},
        "extra": {k: array_spec(v) for k, v in sorted(ep.extra.items())},
    }


def fixed_list(a: np.ndarray) -> pa.Array:
    """(N, d...) float array -> fixed_size_list column, zero-copy over the flat values."""
    a = np.ascontiguousarray(a)
    width = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), width)


def obs_array(obs: np.ndarray | dict[str, np.ndarray]) -> pa.Array:
    if isinstance(obs, dict):
        keys = sorted(obs)
        return pa.StructArray.from_arrays([fixed_list(obs[k]) for k in keys], names=keys)
    return fixed_list(obs)


def column_to_numpy(col: pa.Array | pa.ChunkedArray, spec: dict[str, Any]) -> np.ndarray:
    """A fixed_size_list (or scalar) column back to an (N, *shape) array, without a copy."""
    if isinstance(col, pa.ChunkedArray):
        # combine_chunks copies even a single chunk; a segment's Arrow copy has one.
        col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        flat = col.flatten().to_numpy(zero_copy_only=False)  # flatten() honours the offset
        return flat.reshape((len(col), *spec["shape"]))
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        # what DuckDB and pandas write for an array column: lists, each of the same length
        width = int(np.prod(spec["shape"])) if spec["shape"] else 1
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if col.null_count or (lengths != width).any():
            raise InvalidData(f"a list column holds lists of {sorted(set(lengths.tolist()))[:5]} "
                              f"values (or nulls) where every row has {width}")
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape((len(col), *spec["shape"]))
    return col.to_numpy(zero_copy_only=False)


def _as_float(a: Any, what: str, keep_int: bool = False) -> np.ndarray:
    """Float arrays as they are; integers kept with ``keep_int`` (Discrete actions, integer
    rewards: an export gives back their dtype), else made float32; anything else refused."""
    a = np.asarray(a)
    if a.dtype.kind in "iu" and keep_int:
        return a
    if a.dtype.kind in "iub":
        a = a.astype(np.float32)
    if str(a.dtype) not in FLOAT_DTYPES:
        raise InvalidData(f"{what} has dtype {a.dtype}; expected float32, float64 or integers")
    return a


def normalise(ep: Episode, index: int) -> Episode:
    """Check one episode's shapes and dtypes; 1-D obs/action become (T, 1)."""
    t = len(np.asarray(ep.action))
    if t == 0:
        raise InvalidData(f"episode {index} has no steps")

    def col(a: Any, what: str, rows: int, kind: str = "float") -> np.ndarray:
        keep_int = True  # an integer column (pixels, a Discrete action, a score) keeps its dtype
        a = (_as_float(a, f"episode {index} {what}", keep_int) if kind == "float"
             else np.asarray(a, bool))
        if len(a) != rows:
            raise InvalidData(f"episode {index}: {what} has {len(a)} rows, expected {rows}")
        # a 1-D float column is (T, 1); integer actions (T,) are one Discrete choice per step
        flat = what == "reward" or (what == "action" and a.dtype.kind in "iu")
        return a.reshape(rows, 1) if a.ndim == 1 and not flat else a

    obs = ({k: col(v, f"obs[{k!r}]", t + 1) for k, v in ep.obs.items()}
           if isinstance(ep.obs, dict) else col(ep.obs, "obs", t + 1))
    reward = np.asarray(ep.reward)
    if reward.ndim != 1:
        raise InvalidData(f"episode {index}: reward has shape {reward.shape}, expected ({t},)")
    return Episode(
        obs=obs,
        action=col(ep.action, "action", t),
        reward=col(reward, "reward", t),
        terminated=np.asarray(col(ep.terminated, "terminated", t, "bool")).reshape(t),
        truncated=np.asarray(col(ep.truncated, "truncated", t, "bool")).reshape(t),
        success=ep.success,
        goal=None if ep.goal is None else np.asarray(ep.goal, np.float64).reshape(-1),
        extra={k: np.asarray(v) for k, v in ep.extra.items()},
        info0=None if ep.info0 is None else {k: np.asarray(v) for k, v in ep.info0.items()},
        meta=ep.meta,
    )


def check_same_spec(episodes: Sequence[Episode]) -> dict[str, Any]:
    """All episodes of one ingest share one step schema; return it."""
    spec = step_spec(episodes[0])
    for i, ep in enumerate(episodes[1:], 1):
        other = step_spec(ep)
        if other != spec:
            raise SchemaMismatch(f"episode {i} has step schema {other}, episode 0 has {spec}")
    check_extra_names(spec)
    return spec


STEP_COLUMNS = ("obs", "action", "reward", "terminated", "truncated")


def check_extra_names(spec: dict[str, Any]) -> None:
    """Refuse an extra per-step column whose name ``Version.to_numpy`` gives to another one:
    a step column's own name, or ``obs.<key>`` (an observation key)."""
    for name in spec["extra"]:
        if name in STEP_COLUMNS or name.startswith("obs."):
            raise InvalidData(f"an extra step column is named {name!r}, a name that reads "
                              f"{'a step column' if name in STEP_COLUMNS else 'an observation key'}"
                              "; rename it")


def check_finite(ep: Episode, index: int) -> None:
    """Refuse NaN or inf in observations, actions or rewards, naming the episode and step."""
    arrays = [("reward", ep.reward), ("action", ep.action)]
    arrays += ([(f"obs[{k!r}]", v) for k, v in ep.obs.items()] if isinstance(ep.obs, dict)
               else [("obs", ep.obs)])
    for what, a in arrays:
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            step = int(np.flatnonzero(bad)[0])
            raise InvalidData(
                f"episode {index} step {step}: non-finite value in {what} "
                f"({int(bad.sum())} such steps in this episode); pass --allow-nan to accept"
            )


def episode_uid(ep: Episode) -> str:
    """Content hash of an episode's steps (observations, actions, rewards, flags)."""
    h = hashlib.sha256()
    obs = [ep.obs[k] for k in sorted(ep.obs)] if isinstance(ep.obs, dict) else [ep.obs]
    for a in (*obs, ep.action, ep.reward, ep.terminated, ep.truncated):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:32]


def compare_specs(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str]) -> None:
    """Raise :class:`SchemaMismatch` naming the first difference of two step schemas."""
    for key in ("obs", "action", "reward", "extra"):
        if a.get(key) != b.get(key):
            raise SchemaMismatch(
                f"{key} differs: {names[0]} has {a.get(key)}, {names[1]} has {b.get(key)}"
            )
