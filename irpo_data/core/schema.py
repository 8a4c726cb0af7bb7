"""Arrow schemas of steps and episodes, and validation of incoming episodes.

Steps (one segment file per ingest, rows in episode order)::

    episode_uid  string                 content hash of the episode's steps
    t            int32                  0 .. T-1
    obs          fixed_size_list<float> (a struct of them for a dict observation)
    action       fixed_size_list<float> (a struct of them for a dict action)
    reward       float32 | float64      the producer's dtype, so an export gives back the same bits
    terminated   bool
    truncated    bool
    <extra>      any per-step column the producer kept (a D4RL file's other infos/*)

Episodes (one table per version, one row per episode, in the order they came in)::

    episode_uid, segment, row_start, length, goal, goal_key, return, success, smoothness,
    source, final_obs

A leaf of a dict observation or action is a fixed_size_list of its dtype (a Box, MultiDiscrete
or MultiBinary), a plain integer (a Discrete: its spec has shape ``[]``), a string (a Text: dtype
``string``) or binary (encoded frames: dtype ``binary``). Its spec records its shape and dtype.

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


OBJECT_DTYPES = {str: "string", bytes: "binary"}
"""What an object array of Python values is stored as: a Text's strings, encoded frames."""


def object_dtype(a: np.ndarray) -> str | None:
    """``string`` or ``binary`` for a 1-D object array of only str or only bytes, else None."""
    if a.dtype != object or a.ndim != 1:
        return None
    kinds = {type(v) for v in a}
    if len(kinds) == 1 and (kind := kinds.pop()) in OBJECT_DTYPES:
        return OBJECT_DTYPES[kind]
    return None


def array_spec(a: np.ndarray) -> dict[str, Any]:
    """Shape of one row and dtype: what two versions must share to be combined."""
    return {"shape": list(a.shape[1:]), "dtype": object_dtype(a) or str(a.dtype)}


def obs_spec(obs: np.ndarray | dict[str, np.ndarray]) -> dict[str, Any]:
    """An array's spec, or ``{"fields": {key: spec}}`` of a dict (observations, actions)."""
    if isinstance(obs, dict):
        return {"fields": {k: array_spec(v) for k, v in sorted(obs.items())}}
    return array_spec(obs)


def leaves(value: np.ndarray | dict[str, np.ndarray]) -> list[np.ndarray]:
    """The arrays of an observation or action, a dict's in sorted key order."""
    return [value[k] for k in sorted(value)] if isinstance(value, dict) else [value]


def step_spec(ep: Episode) -> dict[str, Any]:
    """The schema of an episode's steps, as recorded in a version's manifest."""
    return {
        "obs": obs_spec(ep.obs),
        "action": obs_spec(ep.action),
        "reward": {"shape": [], "dtype": str(ep.reward.dtype)},
        "extra": {k: array_spec(v) for k, v in sorted(ep.extra.items())},
    }


def fixed_list(a: np.ndarray) -> pa.Array:
    """(N, d...) float array -> fixed_size_list column, zero-copy over the flat values."""
    a = np.ascontiguousarray(a)
    width = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), width)


def leaf_array(a: np.ndarray) -> pa.Array:
    """One leaf of an observation or action as a column: strings and bytes as string and binary,
    a 1-D integer array (a Discrete) as plain integers, anything else a fixed_size_list."""
    kind = object_dtype(a)
    if kind is not None:
        return pa.array(a.tolist(), pa.string() if kind == "string" else pa.binary())
    if a.ndim == 1 and a.dtype.kind in "iu":
        return pa.array(a)
    return fixed_list(a)


def obs_array(obs: np.ndarray | dict[str, np.ndarray]) -> pa.Array:
    """An observation (or dict action) column: one leaf, or a struct of one per key."""
    if isinstance(obs, dict):
        keys = sorted(obs)
        return pa.StructArray.from_arrays([leaf_array(obs[k]) for k in keys], names=keys)
    return leaf_array(obs)


def action_array(action: np.ndarray | dict[str, np.ndarray]) -> pa.Array:
    """The action column: a struct for a dict action; an array action is a fixed_size_list
    even when 1-D (a Discrete), as it always was, unless it holds strings."""
    if isinstance(action, dict) or object_dtype(action) is not None:
        return obs_array(action)
    return fixed_list(action)


def column_to_numpy(col: pa.Array | pa.ChunkedArray, spec: dict[str, Any]) -> np.ndarray:
    """A fixed_size_list (or scalar) column back to an (N, *shape) array, without a copy; its
    nulls (the steps of episodes that lack an extra column) as zeros (:func:`null_free`)."""
    if isinstance(col, pa.ChunkedArray):
        # combine_chunks copies even a single chunk; a segment's Arrow copy has one.
        col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    if col.null_count and not pa.types.is_list(col.type) and not pa.types.is_large_list(
            col.type):
        col = null_free(col)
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


def null_free(col: pa.Array) -> pa.Array:
    """``col`` with its nulls as zeros of its type (False for flags, "" for strings), where an
    array must have a value: the steps of an episode that lacks an extra column, which SQL sees
    as null and the episode's metadata names (a Minari import's ``infos_absent``)."""
    import pyarrow.compute as pc

    if pa.types.is_fixed_size_list(col.type):
        width = col.type.list_size
        child = col.values.slice(col.offset * width, len(col) * width)
        return pa.FixedSizeListArray.from_arrays(null_free(child) if child.null_count else child,
                                                 width)
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        fill = ""
    elif pa.types.is_boolean(col.type):
        fill = False
    else:
        fill = 0
    return pc.fill_null(col, pa.scalar(fill, col.type))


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


def _objects(a: Any) -> np.ndarray | None:
    """A sequence of only str or only bytes (a Text's strings, encoded frames) as a 1-D object
    array of plain ``str`` or ``bytes``; None for anything else."""
    if isinstance(a, np.ndarray):
        if a.dtype.kind not in "OUS" or a.ndim != 1:
            return None
    elif not isinstance(a, list | tuple) or not a or not isinstance(a[0], str | bytes):
        return None
    values = np.empty(len(a), dtype=object)
    values[:] = [str(v) if isinstance(v, str) else bytes(v) if isinstance(v, bytes) else v
                 for v in a]
    return values if object_dtype(values) is not None else None


def _steps_of(ep: Episode) -> int:
    action = ep.action
    if isinstance(action, dict):
        if not action:
            raise InvalidData("an episode's dict action has no keys")
        action = next(iter(action.values()))
    return len(action)


def normalise(ep: Episode, index: int) -> Episode:
    """Check one episode's shapes and dtypes; 1-D float obs/action become (T, 1). A 1-D
    integer observation or dict-action leaf stays 1-D (one Discrete value per step), as does an
    integer action; strings and bytes become object arrays."""
    t = _steps_of(ep)
    if t == 0:
        raise InvalidData(f"episode {index} has no steps")

    def col(a: Any, what: str, rows: int, kind: str = "float", leaf: bool = False
            ) -> np.ndarray:
        objects = _objects(a) if kind == "float" else None
        if objects is not None:
            a = objects
        else:  # an integer column (pixels, a Discrete, a score) keeps its dtype
            a = (_as_float(a, f"episode {index} {what}", keep_int=True) if kind == "float"
                 else np.asarray(a, bool))
        if len(a) != rows:
            raise InvalidData(f"episode {index}: {what} has {len(a)} rows, expected {rows}")
        # a 1-D float column is (T, 1); 1-D integers (T,) are one Discrete choice per step
        flat = (what == "reward" or objects is not None
                or (a.dtype.kind in "iu" and (what == "action" or leaf)))
        return a.reshape(rows, 1) if a.ndim == 1 and not flat else a

    def tree(value: Any, what: str, rows: int) -> Any:
        if isinstance(value, dict):
            return {k: col(v, f"{what}[{k!r}]", rows, leaf=True) for k, v in value.items()}
        return col(value, what, rows, leaf=what == "obs")

    obs = tree(ep.obs, "obs", t + 1)
    reward = np.asarray(ep.reward)
    if reward.ndim != 1:
        raise InvalidData(f"episode {index}: reward has shape {reward.shape}, expected ({t},)")
    return Episode(
        obs=obs,
        action=tree(ep.action, "action", t),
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
    """All episodes of one ingest share one step schema; return it. An extra step column may be
    absent from some episodes (a Minari dataset whose info keys differ between episodes): those
    episodes' steps hold nulls there. Where present, a column has one shape and dtype."""
    spec = step_spec(episodes[0])
    extra = dict(spec["extra"])
    for i, ep in enumerate(episodes[1:], 1):
        other = step_spec(ep)
        if {k: v for k, v in other.items() if k != "extra"} != {
                k: v for k, v in spec.items() if k != "extra"}:
            raise SchemaMismatch(f"episode {i} has step schema {other}, episode 0 has {spec}")
        for key, column in other["extra"].items():
            if extra.setdefault(key, column) != column:
                raise SchemaMismatch(f"episode {i} has step column {key!r} of {column}, an "
                                     f"earlier episode has it of {extra[key]}")
    spec["extra"] = dict(sorted(extra.items()))
    check_extra_names(spec)
    return spec


STEP_COLUMNS = ("obs", "action", "reward", "terminated", "truncated")


def check_extra_names(spec: dict[str, Any]) -> None:
    """Refuse an extra per-step column whose name ``Version.to_numpy`` gives to another one:
    a step column's own name, ``obs.<key>`` (an observation key) or, for a dict action,
    ``action.<key>``."""
    for name in spec["extra"]:
        if name in STEP_COLUMNS or name.startswith("obs.") or (
                "fields" in spec["action"] and name.startswith("action.")):
            what = ("a step column" if name in STEP_COLUMNS else "an observation key"
                    if name.startswith("obs.") else "an action key")
            raise InvalidData(f"an extra step column is named {name!r}, a name that reads "
                              f"{what}; rename it")


def check_finite(ep: Episode, index: int) -> None:
    """Refuse NaN or inf in observations, actions or rewards, naming the episode and step."""
    arrays = [("reward", ep.reward)]
    for name, value in (("action", ep.action), ("obs", ep.obs)):
        arrays += ([(f"{name}[{k!r}]", v) for k, v in value.items()] if isinstance(value, dict)
                   else [(name, value)])
    for what, a in arrays:
        if a.dtype == object:
            continue  # strings and encoded frames are never NaN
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
    for a in (*leaves(ep.obs), *leaves(ep.action), ep.reward, ep.terminated, ep.truncated):
        if a.dtype == object:  # strings, encoded frames: each value's length, then its bytes
            for v in a:
                data = v.encode() if isinstance(v, str) else bytes(v)
                h.update(len(data).to_bytes(8, "little") + data)
        else:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:32]


def compare_specs(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str]) -> None:
    """Raise :class:`SchemaMismatch` naming the first difference of two step schemas."""
    for key in ("obs", "action", "reward", "extra"):
        if a.get(key) != b.get(key):
            raise SchemaMismatch(
                f"{key} differs: {names[0]} has {a.get(key)}, {names[1]} has {b.get(key)}"
            )
