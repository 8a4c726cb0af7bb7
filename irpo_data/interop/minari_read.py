"""Reading a Minari dataset's files: its metadata, its spaces laid out as the store's columns
(:class:`Layout`), and every episode, straight from either backend's files (whole episodes, no
per-step Python), else through Minari's own storage API.

What each backend holds (:mod:`minari.dataset._storages`): hdf5, one group ``episode_<i>``
with T + 1 observations and T actions, rewards and flags, nested groups for Dicts and Tuples
(``_index_<i>``), strings as UTF-8, JPEG frames as uint8 rows; arrow, one folder per episode of
T + 1 rows (actions, rewards and flags padded), structs for Dicts and Tuples, strings and frames
as string and binary columns, and infos as a struct whose fixed-size lists name their shape.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pyarrow as pa

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData
from irpo_data.core.episode import Episode
from irpo_data.core.ingest import plain
from irpo_data.interop.bounds import check_unpacked, import_limit
from irpo_data.interop.minari_frames import frames_of_arrow, frames_of_hdf5
from irpo_data.interop.minari_spaces import (
    flat_key,
    hdf5_path,
    is_encoded,
    is_nested,
    leaf_paths,
    raw_shape,
    text_of,
)
from irpo_data.interop.minari_spaces import leaves as space_leaves

METADATA = "metadata.json"
HDF5_FILE = "main_data.hdf5"

INFOS_EMPTY = "infos_empty"
"""Episode metadata: the hdf5 episode had an ``infos`` group with no step columns (an env whose
infos are ``{}``), which Minari reads back as ``{}``; without the group it reads None."""
INFOS_ABSENT = "infos_absent"
"""Episode metadata: the info keys other episodes have and this one lacks (its steps hold nulls
there), which an export leaves out of this episode as Minari wrote it."""
RECORDED = "metadata"
"""Episode metadata: what the dataset's ``EpisodeMetadataCallback`` added beside Minari's own
keys (``id``, ``total_steps``, ``seed``, ``options``, the reward statistics), numpy values
tagged with their dtype (:func:`tagged`)."""
MINARI_KEYS = frozenset({"id", "total_steps", "seed", "options", "rewards_sum", "rewards_mean",
                         "rewards_std", "rewards_max", "rewards_min"})
"""The episode metadata Minari writes itself (an export writes them anew)."""


def read_metadata(data: Path) -> dict[str, Any]:
    try:
        meta = fsutil.parse_json((data / METADATA).read_text())
    except (OSError, ValueError) as e:
        raise InvalidData(
            f"{data / METADATA} is not readable JSON ({e}); is it a Minari dataset?"
        ) from None
    if not isinstance(meta, dict) or "data_format" not in meta:
        raise InvalidData(f"{data / METADATA} has no data_format; it is not a Minari dataset")
    spec = meta.get("env_spec")
    if isinstance(spec, str) and spec:  # JSON inside JSON: bounded as the record is
        try:
            fsutil.parse_json(spec)
        except ValueError as e:
            if "nested" in str(e) or "more than" in str(e):
                raise InvalidData(f"{data / METADATA}: its env_spec is {e}; refused") from None
    return meta



# -- spaces --------------------------------------------------------------------------------------


def _spaces(data: Path, meta: dict[str, Any]) -> tuple[gym.Space, gym.Space]:
    """The spaces the metadata declares. A dataset that declares none is refused: Minari would
    make its env from ``env_spec`` to find them, which imports and calls whatever entry point
    the dataset names (any ``module:function``), and a dataset is untrusted input."""
    from minari.serialization import deserialize_space

    if "observation_space" in meta and "action_space" in meta:
        return deserialize_space(meta["observation_space"]), deserialize_space(meta["action_space"])
    raise InvalidData(f"{data / METADATA} declares no observation_space and action_space; "
                      "refusing to make the env its env_spec names to find them (that runs code "
                      "named by the dataset)")


def _minari_storage(data: Path, meta: dict[str, Any]):
    """Minari's reader of ``data``, only once its metadata declares both spaces (else
    ``MinariStorage.read`` makes the env of ``env_spec``: :func:`_spaces`)."""
    from minari.dataset.minari_storage import MinariStorage

    _spaces(data, meta)
    return MinariStorage.read(data)


@dataclass(frozen=True)
class Layout:
    """How a dataset's steps are laid out: each side's space, whether Minari JPEG-encodes its
    image leaves, and the flat key -> path of every leaf."""

    observation_space: gym.Space
    action_space: gym.Space
    jpeg: bool

    @classmethod
    def of(cls, obs: gym.Space, act: gym.Space, meta: dict[str, Any]) -> Layout:
        layout = cls(obs, act, bool(meta.get("jpeg_encoding", True)))  # Minari's default
        for part in ("observations", "actions"):
            leaf_paths(layout.space(part), part[:-1])  # refuses a space with no storage
        return layout

    def space(self, part: str) -> gym.Space:
        return self.observation_space if part == "observations" else self.action_space

    def leaves(self, part: str) -> dict[str, tuple[tuple, gym.Space]]:
        """Flat key -> (path, leaf space); the key is "" for a space that is one leaf."""
        return self._leaves[part]

    @cached_property
    def _leaves(self) -> dict[str, dict[str, tuple[tuple, gym.Space]]]:
        return {part: {flat_key(parts): (parts, leaf)
                       for parts, leaf in space_leaves(self.space(part), part[:-1])}
                for part in ("observations", "actions")}


# -- reading the backends ------------------------------------------------------------------------


def _h5_read(fid: Any, name: str) -> np.ndarray:
    """One whole dataset through h5py's low-level API: a third of the high-level call's cost,
    which is what dominates reading a thousand small episodes."""
    import h5py

    dsid = h5py.h5d.open(fid, name.encode())
    out = np.empty(dsid.shape, dsid.dtype)
    if out.size:
        dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return out


def _h5_side(f: Any, group: str, part: str, layout: Layout) -> Any:
    """One episode's observations or actions: an array, or {flat key: array} of a nested space."""
    out = {}
    for key, (parts, leaf) in layout.leaves(part).items():
        name = "/".join(p for p in (group, part, hdf5_path(parts)) if p)
        where = f"{group} {part}[{key!r}]"
        if is_encoded(leaf, layout.jpeg) or isinstance(leaf, gym.spaces.Text):
            dataset = f[name]
            _check_kind(_h5_kind(dataset), leaf, layout.jpeg, where)
            out[key] = (frames_of_hdf5(dataset) if is_encoded(leaf, layout.jpeg)
                        else text_of(dataset[()]))
        else:  # numbers: the fast read, its dtype checked after
            out[key] = _h5_read(f.id, name)
            _check_kind("number" if out[key].dtype.kind in "biuf" else "other", leaf,
                        layout.jpeg, where)
    return out if is_nested(layout.space(part)) else out[""]


def _h5_kind(dataset: Any) -> str:
    """``string``, ``frames`` (uint8 rows, fixed or variable length) or ``number``."""
    import h5py

    if h5py.check_string_dtype(dataset.dtype) is not None:
        return "string"
    vlen = h5py.check_vlen_dtype(dataset.dtype)
    if vlen is not None and np.dtype(vlen) == np.uint8:
        return "frames"
    if dataset.dtype.kind in "biuf":
        return "frames" if dataset.dtype == np.uint8 and len(dataset.shape) == 2 else "number"
    return "other"


def _check_kind(kind: str, leaf: gym.Space, jpeg: bool, where: str) -> None:
    """Refuse a leaf whose stored values are not what its declared space stores."""
    if is_encoded(leaf, jpeg):
        want = ("frames",)
    elif isinstance(leaf, gym.spaces.Text):
        want = ("string",)
    else:
        want = ("number", "frames")  # a (T, n) uint8 Box looks like frames
    if kind not in want:
        raise InvalidData(f"{where} holds {kind} values, but the declared space is "
                          f"{type(leaf).__name__}{' of JPEG frames' if want == ('frames',) else ''}"
                          "; refused")


def _episodes_hdf5(data: Path, n: int, layout: Layout) -> Iterator[Episode]:
    import h5py

    path = data / HDF5_FILE
    if not h5py.is_hdf5(path):
        raise InvalidData(f"{path} is missing or not HDF5; the Minari dataset is incomplete")
    declared = 0
    with h5py.File(path, "r") as f:
        for i in range(n):
            g = f"episode_{i}"
            if g not in f:
                raise InvalidData(f"{path} has no {g} but its metadata says {n} episodes")
            declared += _h5_declared(f[g])  # before its data is read (gzip unpacks it)
            check_unpacked(declared, f"{path}: episodes 0 to {i}")
            infos = _h5_infos(f[g]["infos"]) if "infos" in f[g] else {}
            ok = infos.get("is_success")
            ep = _with_infos(Episode(obs=_h5_side(f, g, "observations", layout),
                                     action=_h5_side(f, g, "actions", layout),
                                     reward=_h5_read(f.id, f"{g}/rewards"),
                                     terminated=_h5_read(f.id, f"{g}/terminations"),
                                     truncated=_h5_read(f.id, f"{g}/truncations"),
                                     success=None if ok is None or not ok.size
                                     else bool(np.asarray(ok[-1]).reshape(-1)[0])), infos)
            if "infos" in f[g] and not infos:  # an env whose infos are {}: Minari reads {}
                ep.meta = {INFOS_EMPTY: True}  # back, where no infos group reads as None
            yield ep


def _h5_declared(group: Any) -> int:
    """The bytes that every dataset under ``group`` declares (its shape times its item size),
    read from the file's headers alone."""
    import h5py

    total = 0
    for obj in group.values():
        if isinstance(obj, h5py.Group):
            total += _h5_declared(obj)
        elif isinstance(obj, h5py.Dataset):
            total += math.prod(obj.shape or ()) * obj.dtype.itemsize
    return total


def _h5_infos(group: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """Every dataset under an episode's ``infos`` group with a row per step, by ``a/b`` path:
    numbers and flags of any shape, strings (HDF5 gives them back as UTF-8 bytes)."""
    import h5py

    out: dict[str, np.ndarray] = {}
    for key, obj in group.items():
        if isinstance(obj, h5py.Group):
            out |= _h5_infos(obj, f"{prefix}{key}/")
        elif not obj.shape:
            continue  # one value for the whole episode: not a step column
        elif obj.dtype.kind in "biuf":
            out[f"{prefix}{key}"] = obj[()]
        elif h5py.check_string_dtype(obj.dtype) is not None and len(obj.shape) == 1:
            out[f"{prefix}{key}"] = text_of(obj[()])
    return out


def _arrow_infos(col: pa.Array, prefix: str = "") -> dict[str, np.ndarray]:
    """Every leaf of an episode's ``infos`` struct column, by ``a/b`` path: fixed-size lists in
    the shape Minari records on their field (``shape`` metadata), plain numbers, flags and
    strings one per step."""
    out: dict[str, np.ndarray] = {}
    for i, f in enumerate(col.type):
        leaf, key = col.field(i), f"{prefix}{f.name}"
        if pa.types.is_struct(f.type):
            out |= _arrow_infos(leaf, f"{key}/")
        elif pa.types.is_fixed_size_list(f.type):
            values = leaf.flatten().to_numpy(zero_copy_only=False)
            if values.dtype.kind in "biuf":
                out[key] = values.reshape((len(leaf), *_info_shape(f, f.type.list_size)))
        elif pa.types.is_string(f.type) or pa.types.is_large_string(f.type):
            out[key] = text_of(leaf.to_pylist())
        elif not pa.types.is_nested(f.type):
            values = leaf.to_numpy(zero_copy_only=False)
            if values.dtype.kind in "biuf":
                out[key] = values
    return out


def _info_shape(field: pa.Field, width: int) -> tuple[int, ...]:
    """A fixed-size-list info's shape per step: its ``shape`` metadata (``"2,3"``), as Minari
    writes it, else its width."""
    shape = (field.metadata or {}).get(b"shape")
    if shape:
        try:
            dims = tuple(int(d) for d in shape.split(b","))
            if int(np.prod(dims)) == width:
                return dims
        except ValueError:
            pass
    return (width,)


def _with_infos(ep: Episode, infos: dict[str, np.ndarray]) -> Episode:
    """Minari's infos as step columns ``infos_<key>`` (the info after each step) and, where
    they have T + 1 rows, the reset's info as ``info0``."""
    t = len(ep.reward)
    for key, values in infos.items():
        if len(values) == t + 1:
            ep.extra[f"infos_{key}"] = values[1:]
            ep.info0 = (ep.info0 or {}) | {f"infos_{key}": values[0]}
        elif len(values) == t:
            ep.extra[f"infos_{key}"] = values
    return ep


def _fixed(col: pa.Array, shape: tuple[int, ...]) -> np.ndarray:
    """A fixed_size_list column -> (N, *shape), reading the flat values once."""
    return col.flatten().to_numpy(zero_copy_only=False).reshape((len(col), *shape))


def _read_arrow_folder(folder: Path, fmt: str) -> pa.Table:
    files = sorted(folder.glob(f"*.{fmt}"))
    if not files:
        raise InvalidData(f"{folder} holds no .{fmt} file; the Minari dataset is incomplete")
    if fmt == "parquet":
        import pyarrow.parquet as pq

        from irpo_data.interop.parquet import unpacked_bytes

        check_unpacked(sum(unpacked_bytes(f) for f in files), f"{folder}")
        tables = [pq.read_table(f) for f in files]
    else:
        import pyarrow.ipc as ipc

        tables = [ipc.open_file(pa.memory_map(str(f))).read_all() for f in files]
    return pa.concat_tables(tables).combine_chunks()


def _arrow_leaf(col: pa.Array, parts: tuple) -> pa.Array:
    for p in parts:
        col = col.field(str(p))
    return col


def _arrow_side(table: pa.Table, part: str, layout: Layout, rows: int) -> Any:
    """One episode's observations or actions (``rows`` of them: actions carry a padding row)."""
    column = table.column(part).chunk(0)
    out = {}
    for key, (parts, leaf) in layout.leaves(part).items():
        col = _arrow_leaf(column, parts)[:rows]
        _check_kind(_arrow_kind(col.type), leaf, layout.jpeg, f"{part}[{key!r}]")
        if is_encoded(leaf, layout.jpeg):
            out[key] = frames_of_arrow(col)
        elif isinstance(leaf, gym.spaces.Text):
            out[key] = text_of(col.to_pylist())
        elif pa.types.is_fixed_size_list(col.type):
            out[key] = _fixed(col, raw_shape(leaf, layout.jpeg))
        else:
            out[key] = col.to_numpy(zero_copy_only=False)
    return out if is_nested(layout.space(part)) else out[""]


def _arrow_kind(kind: pa.DataType) -> str:
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return "string"
    if pa.types.is_binary(kind) or pa.types.is_large_binary(kind):
        return "frames"
    if pa.types.is_fixed_size_list(kind):
        kind = kind.value_type
    return "number" if (pa.types.is_integer(kind) or pa.types.is_floating(kind)
                        or pa.types.is_boolean(kind)) else "other"


def _episodes_arrow(data: Path, n: int, layout: Layout, fmt: str) -> Iterator[Episode]:
    for i in range(n):
        table = _read_arrow_folder(data / str(i), fmt)
        t = table.num_rows - 1  # actions, rewards and flags carry one padding row at the end

        def scalar(name: str, t: int = t, table: pa.Table = table) -> np.ndarray:
            return table.column(name).chunk(0).to_numpy(zero_copy_only=False)[:t]

        success, infos = None, {}
        if "infos" in table.column_names:
            infos = _arrow_infos(table.column("infos").chunk(0))
            ok = infos.get("is_success")
            if ok is not None and len(ok):
                success = bool(np.asarray(ok[-1]).reshape(-1)[0])
        yield _with_infos(Episode(obs=_arrow_side(table, "observations", layout, t + 1),
                                  action=_arrow_side(table, "actions", layout, t),
                                  reward=scalar("rewards"), terminated=scalar("terminations"),
                                  truncated=scalar("truncations"), success=success), infos)


def _episodes_minari_api(data: Path, n: int, meta: dict[str, Any]) -> Iterator[Episode]:
    """Any other backend, through Minari's storage (slower, but it knows the format)."""
    for ep in _minari_storage(data, meta).get_episodes(range(n)):
        infos = ep.get("infos") or {}
        ok = infos.get("is_success")
        yield Episode(obs=ep["observations"], action=ep["actions"], reward=ep["rewards"],
                      terminated=ep["terminations"], truncated=ep["truncations"],
                      success=None if ok is None or not len(ok) else bool(ok[-1]))


def read_episodes(data: Path, meta: dict[str, Any] | None = None) -> list[Episode]:
    """Every episode of the Minari dataset in ``data``, in episode-id order. Metadata that
    disagrees with the data (the episode count, the spaces' shapes) is refused, naming both."""
    meta = meta or read_metadata(data)
    try:
        obs_space, act_space = _spaces(data, meta)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InvalidData(f"{data / METADATA}: its spaces do not deserialise "
                          f"({type(e).__name__}: {str(e)[:200]})") from None
    layout = Layout.of(obs_space, act_space, meta)
    n = meta.get("total_episodes", 0)
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise InvalidData(f"{data / METADATA}: total_episodes is {n!r}, not a count")
    fmt = meta["data_format"]
    present = _episodes_present(data, fmt)
    if present is not None and present != n:
        raise InvalidData(f"{data / METADATA} says total_episodes {n}, but the data holds "
                          f"{present} episodes; refused")
    steps = _declared_steps(data, meta, n, layout)
    try:
        if fmt == "hdf5":
            episodes = list(_bounded(_episodes_hdf5(data, n, layout), data, steps))
        elif fmt in ("arrow", "parquet"):
            episodes = list(_bounded(_episodes_arrow(data, n, layout, fmt), data, steps))
        else:
            episodes = list(_bounded(iter(_episodes_other(data, n, fmt, meta)), data, steps))
    except (ValueError, KeyError, TypeError, AttributeError, OSError, UnicodeDecodeError,
            pa.ArrowException) as e:
        raise InvalidData(f"{data}: the episodes do not match the metadata "
                          f"({type(e).__name__}: {str(e).splitlines()[0][:200]})") from None
    for i, ep in enumerate(episodes):
        _check_shapes(ep, i, layout)
    _mark_absent_infos(episodes)
    for ep, recorded in zip(episodes, _episode_metadata(data, len(episodes), meta), strict=True):
        ep.meta = {**(ep.meta or {}), **(recorded or {})} or None
    return episodes


def _declared_steps(data: Path, meta: dict[str, Any], n: int, layout: Layout) -> int | None:
    """The metadata's ``total_steps`` (None where it has none), refused when it is not a count
    or when that many steps of the declared spaces would unpack past the import limit."""
    if "total_steps" not in meta:
        return None
    steps = meta["total_steps"]
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise InvalidData(f"{data / METADATA}: total_steps is {steps!r}, not a count")
    check_unpacked((steps + n) * _step_bytes(layout),
                   f"{data}: its {steps:,} steps (total_steps)")
    return steps


def _step_bytes(layout: Layout) -> int:
    """The bytes of one step of the declared spaces (a reward, two flags and every numeric leaf;
    strings and encoded frames count as they are read)."""
    total = 8 + 2
    for part in ("observations", "actions"):
        for _, leaf in layout.leaves(part).values():
            if not (isinstance(leaf, gym.spaces.Text) or is_encoded(leaf, layout.jpeg)):
                total += math.prod(raw_shape(leaf, layout.jpeg)) * np.dtype(leaf.dtype).itemsize
    return total


def _bounded(episodes: Iterator[Episode], data: Path, steps: int | None) -> Iterator[Episode]:
    """``episodes`` as read, stopped as soon as they hold more steps than ``total_steps``
    declares or more bytes than the import limit; at the end, steps that fall short of
    ``total_steps`` are refused too: a count that disagrees with the data is not kept."""
    limit, seen, held = import_limit(), 0, 0
    for ep in episodes:
        seen += len(ep.reward)
        held += _episode_bytes(ep)
        if steps is not None and seen > steps:
            raise InvalidData(f"{data / METADATA} says total_steps {steps:,}, but the data holds "
                              "more steps; refused")
        if held > limit:
            check_unpacked(held, f"{data}: its episodes")
        yield ep
    if steps is not None and seen != steps:
        raise InvalidData(f"{data / METADATA} says total_steps {steps:,}, but the data holds "
                          f"{seen:,} steps; refused")


def _episode_bytes(ep: Episode) -> int:
    """The bytes an episode's arrays hold (strings and frames by their length)."""
    def size(value: Any) -> int:
        if isinstance(value, dict):
            return sum(size(v) for v in value.values())
        array = np.asarray(value)
        if array.dtype.kind == "O":
            return sum(len(x) if isinstance(x, bytes | str) else 8 for x in array.ravel())
        return array.nbytes

    return sum(size(v) for v in (ep.obs, ep.action, ep.reward, ep.extra))


def _mark_absent_infos(episodes: list[Episode]) -> None:
    """Name, in each episode's metadata, the info keys other episodes have and it lacks (the
    store holds nulls there; Minari reads such a dataset, each episode with its own keys)."""
    columns = {c for ep in episodes for c in ep.extra if c.startswith("infos_")}
    for ep in episodes:
        absent = sorted(c[len("infos_"):] for c in columns - set(ep.extra))
        if absent:
            ep.meta = {**(ep.meta or {}), INFOS_ABSENT: absent}


def _episode_metadata(data: Path, n: int, meta: dict[str, Any]) -> list[dict[str, Any] | None]:
    """Each episode's seed and reset options as Minari recorded them, and the keys a custom
    ``EpisodeMetadataCallback`` added (:data:`RECORDED`); None where there are none."""
    try:
        records = list(_minari_storage(data, meta).get_episode_metadata(range(n)))
    except Exception:  # noqa: BLE001 - a dataset without per-episode metadata
        return [None] * n
    out = []
    for r in records:
        kept = {k: r[k] for k in ("seed", "options") if r.get(k) is not None}
        added = {k: tagged(v) for k, v in r.items() if k not in MINARI_KEYS}
        out.append({**plain(kept), **({RECORDED: added} if added else {})} or None)
    return out


def tagged(value: Any) -> Any:
    """An episode-metadata value as JSON that :func:`untagged` gives back with its type: numpy
    arrays and scalars as ``{"numpy": dtype, "value": …}``, dicts key by key."""
    if isinstance(value, dict):
        return {str(k): tagged(v) for k, v in value.items()}
    if isinstance(value, np.ndarray | np.generic):
        return {"numpy": str(value.dtype), "value": value.tolist()}
    return plain(value)


def untagged(value: Any) -> Any:
    """:func:`tagged`'s value back: numpy values with their dtype and shape."""
    if isinstance(value, dict) and set(value) == {"numpy", "value"}:
        return np.asarray(value["value"], dtype=np.dtype(value["numpy"]))[()]
    if isinstance(value, dict):
        return {k: untagged(v) for k, v in value.items()}
    return value


def _episodes_present(data: Path, fmt: Any) -> int | None:
    """How many episodes the backend's files hold (None for a backend read through Minari)."""
    if fmt == "hdf5":
        import h5py

        path = data / HDF5_FILE
        if not h5py.is_hdf5(path):
            raise InvalidData(f"{path} is missing or not HDF5; the Minari dataset is incomplete")
        with h5py.File(path, "r") as f:
            return sum(1 for k in f if k.startswith("episode_"))
    if fmt in ("arrow", "parquet"):
        return sum(1 for p in data.iterdir() if p.is_dir() and p.name.isdigit())
    return None


def _episodes_other(data: Path, n: int, fmt: Any, meta: dict[str, Any]) -> list[Episode]:
    try:
        return list(_episodes_minari_api(data, n, meta))
    except Exception as e:  # noqa: BLE001 - Minari raises anything for a format it lacks
        raise InvalidData(f"{data / METADATA}: data_format {fmt!r} is not one Minari reads "
                          f"here ({type(e).__name__}); known: hdf5, arrow") from None


def _check_shapes(ep: Episode, i: int, layout: Layout) -> None:
    """Refuse an episode whose leaves do not have the declared spaces' shape per step."""
    for part, value in (("observations", ep.obs), ("actions", ep.action)):
        got_all = value if isinstance(value, dict) else {"": value}
        for key, (_, leaf) in layout.leaves(part).items():
            want = raw_shape(leaf, layout.jpeg)
            got = tuple(np.asarray(got_all[key]).shape[1:]) if key in got_all else None
            if got != want:
                label = f"{part}[{key!r}]" if key else part
                raise InvalidData(f"episode {i}: {label} have shape {got} per step, but the "
                                  f"declared {part[:-1]} space has {want}; refused")
