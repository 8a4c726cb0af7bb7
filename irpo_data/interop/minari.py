"""Minari datasets in and out: both storage backends (hdf5, arrow), every space Minari stores
(its columns: :mod:`irpo_data.interop.minari_spaces`), as observations and as actions.

A Minari dataset on disk (``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``)::

    <root>/<namespace>/<name>-v<N>/
      data/
        metadata.json               dataset_id, data_format, observation/action space, env_spec
        main_data.hdf5              hdf5: one group episode_<i> of T+1 observations, T actions …
        <i>/part-0.arrow            arrow: one folder per episode, T+1 rows (actions padded)
        <i>/metadata.json

Import reads each backend's files directly (:mod:`irpo_data.interop.minari_read`: whole
episodes, no per-step Python), which is what makes it several times faster than
``MinariDataset.iterate_episodes``; a backend it does not know is read through Minari's own
storage API. Export writes through Minari's storage API
(``MinariStorage.new`` + ``update_episodes``, what ``minari.create_dataset_from_buffers`` calls)
into a hidden folder that is renamed into place, so ``minari.load_dataset`` gives back every
observation (all T+1), action, reward, flag and info bit for bit, dtypes included, JPEG frames
as the very files they were (:mod:`irpo_data.interop.minari_frames`), and each episode's seed,
options and reward statistics.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NameExists, SchemaMismatch
from irpo_data.base.fsutil import sha256_file
from irpo_data.core.episode import Episode
from irpo_data.core.schema import OBJECT_DTYPES
from irpo_data.interop.minari_frames import Patch, placeholder, put_frames
from irpo_data.interop.minari_read import (
    INFOS_ABSENT,
    INFOS_EMPTY,
    METADATA,
    RECORDED,
    Layout,
    read_episodes,
    read_metadata,
    untagged,
)
from irpo_data.interop.minari_spaces import is_encoded, is_nested, leaf_out, nest, space_spec
from irpo_data.task.card import add_card, derived_card, is_derived, known_cards, load_task

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

BACKENDS = ("arrow", "hdf5")
KEPT = ("dataset_id", "env_spec", "eval_env_spec", "observation_space", "action_space", "author",
        "author_email", "code_permalink", "requirements", "ref_min_score", "ref_max_score",
        "num_episodes_average_score", "algorithm_name", "description", "minari_version",
        "jpeg_encoding")
"""The metadata an import keeps (in the manifest) and an export writes back."""


# -- where a dataset is -------------------------------------------------------------------------


def minari_root() -> Path:
    """Where Minari keeps local datasets: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``.

    Unlike ``minari.storage.get_dataset_path`` this creates nothing."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def resolve_dataset(dataset: str | os.PathLike) -> tuple[Path, str]:
    """A dataset folder, its ``data`` folder, or a local dataset id -> (data folder, label).

    The label is the id when ``dataset`` was found as an id, else the absolute path."""
    path = Path(dataset).expanduser()
    for data in (path / "data", path):
        if (data / METADATA).is_file():
            return data, str(path.resolve())
    root = minari_root()
    by_id = root / str(dataset) / "data"
    if not path.is_absolute() and (by_id / METADATA).is_file():
        return by_id, str(dataset)
    where = "a folder without one" if path.exists() else f"no local dataset with that id in {root}"
    raise InvalidData(
        f"{dataset} is not a Minari dataset (no data/metadata.json; {where}); pass a dataset "
        "folder or the id of a downloaded one (irpo-data never downloads: `minari download ID`)"
    )


def dataset_checksum(data: Path) -> str:
    """sha256 over every file under the ``data`` folder: relative path and content sha256 of
    each, in sorted order."""
    h = hashlib.sha256()
    for f in sorted(p for p in data.rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(data).as_posix()}\0{sha256_file(f)}\n".encode())
    return h.hexdigest()


def env_id_of(meta: dict[str, Any]) -> str | None:
    spec = meta.get("env_spec")
    if not spec:
        return None
    try:
        return json.loads(spec).get("id")
    except (TypeError, ValueError):
        return None


def infer_task(env_id: str | None) -> str | None:
    """The task whose card's ``env_id`` is ``env_id`` (else the same id without its version
    suffix, so HalfCheetah-v4 data finds the HalfCheetah-v5 card), or None. A card that an
    import derived (:func:`irpo_data.task.card.is_derived`) is not a match: an import of its env
    derives it again, so that what the import records does not depend on whether this process
    has met that card before (a rebuild, another store opened)."""
    if not env_id:
        return None
    cards = [c for c in known_cards() if not is_derived(c)]
    for card in cards:
        if card.env_id == env_id:
            return card.name
    stem = env_id.rsplit("-v", 1)[0]
    hits = [c.name for c in cards if c.env_id.rsplit("-v", 1)[0] == stem]
    return hits[0] if len(hits) == 1 else None


# -- import --------------------------------------------------------------------------------------


def import_minari(
    store: StoreCore,
    dataset: str,
    task: str | None = None,
    name: str | None = None,
    allow_nan: bool = False,
) -> Version:
    """Import a local Minari dataset (an id such as ``mujoco/halfcheetah/medium-v0``, a dataset
    folder or its ``data`` folder) as one new version.

    ``task`` defaults to the task card whose ``env_id`` is the dataset's env spec id. Each
    episode keeps all T+1 observations; ``success`` is the last ``infos['is_success']`` where
    the dataset has it.
    """
    data, label = resolve_dataset(dataset)
    fsutil.refuse_links(data)
    meta = read_metadata(data)
    episodes = read_episodes(data, meta)
    if not episodes:
        raise InvalidData(f"Minari dataset {label} has no episodes; there is nothing to import")
    env_id = env_id_of(meta)
    params: dict[str, Any] = {
        "format": "minari",
        "dataset": label,
        "dataset_id": meta.get("dataset_id"),
        "backend": meta["data_format"],
        "env_id": env_id,
        "checksum": dataset_checksum(data),
        "minari": {k: meta[k] for k in KEPT if k in meta},  # written back by export_minari
    }
    order = list(episodes[0].extra)
    if order != sorted(order):  # the store keeps infos by name; Minari's arrow files in order
        params["infos_order"] = order
    if task is None:
        task = infer_task(env_id)
        params["task_inferred"] = task is not None
        if task is None and env_id:  # an env no card names: a card of its own, kept in the store
            derived = add_card(derived_card(env_id), f"store {store.location}")
            task, params["task_derived"] = derived.name, True
    source_id = meta.get("dataset_id") or label
    version = store.ingest(episodes, task=task, op="import", params=params,
                           source=f"import:{source_id}", name=name, allow_nan=allow_nan)
    if params.get("task_derived"):
        store.keep_card(load_task(task))  # written once the version is
    return version


# -- export --------------------------------------------------------------------------------------


def _box(spec: dict[str, Any]) -> gym.spaces.Box:
    """A Box of a stored column's shape and dtype over its dtype's range (floats: unbounded).
    Strings and frames have no such space: without the source's, they are refused."""
    if spec["dtype"] in OBJECT_DTYPES.values():
        raise SchemaMismatch(f"a {spec['dtype']} column has no Minari space but the one it was "
                             "imported with, and this version's lineage has none")
    dtype = np.dtype(spec["dtype"])
    if dtype.kind in "iu":
        info = np.iinfo(dtype)
        return gym.spaces.Box(info.min, info.max, shape=tuple(spec["shape"]), dtype=dtype)
    return gym.spaces.Box(-np.inf, np.inf, shape=tuple(spec["shape"]), dtype=dtype)


def _obs_space(spec: dict[str, Any]) -> gym.Space:
    """Boxes of the stored shapes; a nested observation's ``a/b`` keys as nested Dicts."""
    if "fields" not in spec:
        return _box(spec)
    tree: dict[str, Any] = {}
    for key, leaf in spec["fields"].items():
        *parents, last = key.split("/")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = _box(leaf)

    def build(node: dict[str, Any]) -> gym.spaces.Dict:
        return gym.spaces.Dict({k: build(v) if isinstance(v, dict) else v
                                for k, v in node.items()})

    return build(tree)


def _env_spec(card) -> Any:
    """The task's env spec, complete (entry point, time limit) where the project defines the
    env, so that ``recover_environment()`` makes it in a fresh process."""
    from gymnasium.envs.registration import EnvSpec

    if card is None or not card.env_id:
        return None
    if card.entry_point:
        return EnvSpec(id=card.env_id, entry_point=card.entry_point,
                       max_episode_steps=card.max_episode_steps)
    if card.env_id in gym.registry:
        return gym.spec(card.env_id)
    return EnvSpec(id=card.env_id, max_episode_steps=card.max_episode_steps)


def minari_source(version: Version) -> tuple[Version, dict[str, Any]] | None:
    """The nearest version in ``version``'s lineage (itself first) imported from Minari, with
    the metadata it kept; None when none was."""
    store, seen, frontier = version.store, set(), [version.id]
    while frontier:
        vid = frontier.pop(0)
        if vid in seen:
            continue
        seen.add(vid)
        try:
            v = store.get(vid)
        except Exception:  # noqa: BLE001 - a parent gc'd or damaged: lineage stops there
            continue
        params = v.manifest["op"].get("params", {})
        if v.manifest["op"].get("kind") == "import" and isinstance(params.get("minari"), dict):
            return v, params["minari"]
        frontier += v.parents
    return None


def _spaces_out(version: Version, source: dict[str, Any] | None, spec, jpeg: bool = False
                ) -> tuple[Any, Any]:
    """The source's spaces where the columns they map to are the version's, else the task
    env's (bounds included), else Boxes of the stored shapes over (-inf, inf)."""
    from minari.serialization import deserialize_space

    def fits(obs: gym.Space, act: gym.Space) -> bool:
        try:
            return (space_spec(obs, "observation", jpeg) == version.spec["obs"]
                    and space_spec(act, "action", jpeg) == version.spec["action"])
        except SchemaMismatch:
            return False

    if source and "observation_space" in source and "action_space" in source:
        obs, act = (deserialize_space(source["observation_space"]),
                    deserialize_space(source["action_space"]))
        if fits(obs, act):
            return obs, act
    if spec is not None and _registered(spec):  # never an entry point a dataset names
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = gym.make(spec.id)
            obs, act = env.observation_space, env.action_space
            env.close()
            if fits(obs, act):
                return obs, act
        except Exception:  # noqa: BLE001 - no simulator here: the stored shapes will do
            pass
    return _obs_space(version.spec["obs"]), _obs_space(version.spec["action"])


EXPORT_TMP = ".tmp-irpo-"
"""The prefix of an export's temporary folder in a Minari root (then its pid)."""


def _leaf_specs(spec: dict[str, Any]) -> list[dict[str, Any]]:
    return list(spec["fields"].values()) if "fields" in spec else [spec]


def _export_bytes(version: Version) -> int:
    """A generous estimate of the bytes an export writes: every stored value of every step and
    final observation at 8 bytes (HDF5 and Arrow store them uncompressed), doubled; strings and
    frames at eight times the bytes of the segments that hold them."""
    spec = version.spec
    numeric = [s for s in (*_leaf_specs(spec["obs"]), *_leaf_specs(spec["action"]),
                           *spec.get("extra", {}).values())
               if s.get("dtype") not in OBJECT_DTYPES.values()]
    width = sum(int(np.prod(s.get("shape", []))) for s in numeric) + 3
    rows = int(version.manifest.get("steps", 0)) + int(version.manifest.get("episodes", 0))
    need = 2 * 8 * width * rows + (1 << 20)
    if len(numeric) < len(_leaf_specs(spec["obs"])) + len(_leaf_specs(spec["action"])) + len(
            spec.get("extra", {})):
        need += 8 * sum(version.store.segment_path(s).stat().st_size
                        for s in version.manifest["segments"])
    return need


def _check_space(version: Version, root: Path) -> None:
    """Refuse, in one line and before writing, an export the disk under ``root`` cannot hold
    (h5py ends the process on a full disk instead of raising)."""
    need, free = _export_bytes(version), shutil.disk_usage(root).free
    if need > free:
        raise InvalidData(f"exporting {version.label} needs about {need / 1e6:,.0f} MB and "
                          f"{root} has {free / 1e6:,.0f} MB free; nothing was written")


def _registered(spec) -> bool:
    """Whether ``spec`` is an env this process registered itself (Gymnasium's own or a task
    card's), with that registration's entry point: a stored spec naming anything else is data
    from a dataset, and its entry point is never imported or called."""
    known = gym.registry.get(spec.id)
    return known is not None and known.entry_point == spec.entry_point


def _metadata_out(version: Version, dataset_id: str, found, minari_version: str
                  ) -> dict[str, Any]:
    """What the export's metadata says: the source's authorship, requirements and reference
    scores kept; for a derived version, which op made it from which ids."""
    source_version, source = found if found else (None, {})
    meta = {k: source[k] for k in ("author", "author_email", "code_permalink", "requirements",
                                   "ref_min_score", "ref_max_score",
                                   "num_episodes_average_score") if k in source}
    for k in ("author", "author_email"):  # Minari's API takes sets; its JSON has lists
        if k in meta:
            meta[k] = set(meta[k]) if isinstance(meta[k], list | tuple) else {meta[k]}
    op = version.manifest["op"]["kind"]
    if source_version is not None and source_version.id == version.id:
        meta |= {k: source[k] for k in ("algorithm_name", "description") if k in source}
    else:
        made = (f"irpo-data {op} of {', '.join(p[:12] for p in version.parents)}"
                if version.parents else f"irpo-data {op}")
        origin = (f"; from Minari {source.get('dataset_id')}: {source.get('description', '')}"
                  if source else "")
        meta |= {"algorithm_name": f"irpo-data {op}",
                 "description": f"version {version.label} ({version.id}), {made}{origin}"}
    return meta | {"dataset_id": dataset_id, "minari_version": minari_version}


def reward_stats(rewards: np.ndarray) -> dict[str, float]:
    """The reward statistics Minari's data collector writes into each episode's metadata
    (``EpisodeMetadataCallback``): the sum, mean, standard deviation (``np.std``, ddof 0),
    maximum and minimum of the episode's rewards, in their stored dtype."""
    r = np.asarray(rewards)
    return {"rewards_sum": float(r.sum()), "rewards_mean": float(r.mean()),
            "rewards_std": float(r.std()), "rewards_max": float(r.max()),
            "rewards_min": float(r.min())}


def _side_out(layout: Layout, part: str, value: Any) -> tuple[Any, list[Patch]]:
    """One episode's stored observations or actions as Minari's writer takes them, with the
    encoded frames that go in place of the black ones it is given."""
    flat = value if isinstance(value, dict) else {"": value}
    out, patches = {}, []
    for key, (parts, leaf) in layout.leaves(part).items():
        values = flat[key]
        if is_encoded(leaf, layout.jpeg):
            out[key] = placeholder(leaf.shape, len(values))
            patches.append((part, parts, values))
        else:
            out[key] = leaf_out(leaf, values)
    return nest(layout.space(part), out) if is_nested(layout.space(part)) else out[""], patches


def _buffers(version: Version, layout: Layout, backend: str) -> Iterator[tuple[Any, list]]:
    """One ``EpisodeBuffer`` per episode, from :meth:`Version.iter_episodes`, with the frames
    to put in place (:func:`put_frames`): its observations and actions nested and typed as the
    spaces are, its ``infos_*`` columns (with the reset's info where kept) as Minari infos,
    its seed and options."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    info_columns = _info_order(version, [c for c in version.spec["extra"]
                                         if c.startswith("infos_")])
    for ep in version.iter_episodes(columns=info_columns):
        obs, obs_frames = _side_out(layout, "observations", ep.obs)
        actions, action_frames = _side_out(layout, "actions", ep.action)
        meta = ep.meta or {}
        absent = {f"infos_{key}" for key in meta.get(INFOS_ABSENT, [])}
        infos = _infos_out(ep, [c for c in info_columns if c not in absent], backend)
        yield EpisodeBuffer(observations=obs, actions=actions, rewards=ep.reward,
                            terminations=ep.terminated, truncations=ep.truncated,
                            infos=infos or ({} if meta.get(INFOS_EMPTY) else None),
                            seed=meta.get("seed"), options=meta.get("options")), \
            obs_frames + action_frames


def episode_metadata_out(version: Version) -> list[dict[str, Any]]:
    """Each episode's metadata that a custom ``EpisodeMetadataCallback`` of its Minari source
    added (:data:`~irpo_data.interop.minari_read.RECORDED`), as that source stored it: what an
    export writes beside the reward statistics."""
    return [untagged((meta or {}).get(RECORDED, {})) for meta in version.episode_meta()]


def _info_order(version: Version, columns: list[str]) -> list[str]:
    """The info columns in the order the Minari source wrote them (an arrow file's struct keeps
    that order, and Minari cannot read back a combination of files that disagree on it), the
    rest after them by name."""
    found = minari_source(version)
    order = found[0].manifest["op"]["params"].get("infos_order", []) if found else []
    first = [c for c in order if c in columns]
    return first + [c for c in columns if c not in first]


def _arrow_dropped(version: Version) -> list[str]:
    """The ``infos_*`` columns an arrow export leaves out: those without a reset row (a D4RL
    file's), which Minari's arrow backend cannot store beside T + 1 observations."""
    kept = set(version.info0() or {})
    return [c for c in version.spec["extra"] if c.startswith("infos_") and c not in kept]


def _info_out(values: np.ndarray, backend: str) -> Any:
    """One info's steps as Minari's writer takes them so that it reads them back as they were:
    strings as a list of str; in arrow a 1-D column as a list of its (numpy) values, which
    Minari writes as a plain column (it cannot read back a 1-D array it wrote)."""
    if values.dtype == object:
        return [str(v) for v in values]
    if backend == "arrow" and values.ndim == 1:
        return list(values)
    return values


def _infos_out(ep: Episode, columns: list[str], backend: str) -> dict[str, Any]:
    """``infos_a/b`` columns as Minari's infos dict, nested by ``/``; in arrow only those with
    the reset's row (:func:`_arrow_dropped`)."""
    out: dict[str, Any] = {}
    for column in columns:
        values = ep.extra[column]
        if ep.info0 is not None and column in ep.info0:
            first = np.asarray(ep.info0[column]).reshape((1, *values.shape[1:]))
            values = np.concatenate([first.astype(values.dtype), values])
        elif backend == "arrow":
            continue  # arrow keeps infos beside the T + 1 observations: see _arrow_dropped
        *parents, last = column[len("infos_"):].split("/")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = _info_out(values, backend)
    return out


def _check_writable(layout: Layout, backend: str) -> None:
    """Refuse, before writing, what Minari's backend cannot write: its arrow writer does not
    pad encoded image actions to the T + 1 rows of the episode's table."""
    if backend == "arrow" and any(is_encoded(leaf, layout.jpeg)
                                  for _, leaf in layout.leaves("actions").values()):
        raise InvalidData("Minari's arrow backend cannot write JPEG-encoded image actions; "
                          "export this version with backend hdf5")


def _write_episodes(storage, version: Version, layout: Layout, backend: str) -> None:
    """Every episode through Minari's writer (one call, or one per episode where stored frames
    go in place of the ones it writes), then each episode's reward statistics."""
    stats: list[dict[str, float]] = []
    encoded = any(is_encoded(leaf, layout.jpeg) for part in ("observations", "actions")
                  for _, leaf in layout.leaves(part).values())

    def buffers() -> Iterator[tuple[Any, list[Patch]]]:
        for buffer, patches in _buffers(version, layout, backend):
            stats.append(reward_stats(buffer.rewards))
            yield buffer, patches

    if encoded:
        for i, (buffer, patches) in enumerate(buffers()):
            storage.update_episodes([buffer])
            put_frames(storage.data_path, backend, i, patches)
    else:
        storage.update_episodes(buffer for buffer, _ in buffers())
    added = episode_metadata_out(version)
    storage.update_episode_metadata([a | s for a, s in zip(added, stats, strict=True)],
                                    range(len(stats)))
    storage.update_metadata({"dataset_size": storage.get_size()})


def _write_namespaces(root: Path, dataset_id: str) -> None:
    """Minari's namespace_metadata.json for the id's namespace and its parents, where missing."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import NAMESPACE_METADATA_FILENAME

    namespace = parse_dataset_id(dataset_id)[0]
    if not namespace:
        return
    from irpo_data.base.outputs import write_text

    parts = namespace.split("/")
    for i in range(1, len(parts) + 1):
        meta = root.joinpath(*parts[:i], NAMESPACE_METADATA_FILENAME)
        if not meta.exists():
            meta.parent.mkdir(parents=True, exist_ok=True)
            write_text(meta, "{}", "Minari dataset")  # never through a link planted there


def _check_destination(root: Path, final: Path, overwrite: bool) -> None:
    """Refuse, in one line and before any work, a dataset folder that an export may not write:
    one reached through a link below the datasets root (a namespace folder linked elsewhere,
    into a store say), one that resolves into a store, one that exists (unless ``overwrite``),
    and, with ``overwrite``, anything there but a Minari dataset folder."""
    from minari.namespace import NAMESPACE_METADATA_FILENAME

    from irpo_data.base.outputs import refuse_in_store

    folder = root
    for part in final.relative_to(root).parts:
        folder = folder / part
        for path in (folder, folder.parent / NAMESPACE_METADATA_FILENAME):
            if path.is_symlink() and path != root / NAMESPACE_METADATA_FILENAME:
                raise InvalidData(f"refusing to write the Minari dataset {final}: {path} is a "
                                  "symlink, and an export never writes through a link")
        if folder.exists() and not folder.is_dir():
            raise InvalidData(f"cannot write the Minari dataset {final}: {folder} is not a "
                              "folder")
    refuse_in_store(final, "Minari dataset")
    if final.exists() and not overwrite:
        raise NameExists(
            f"Minari dataset {str(final.relative_to(root))!r} already exists at {final}; pick "
            "another id (e.g. bump its -vN) or pass --overwrite"
        )
    if final.exists() and not (final / "data" / METADATA).is_file():
        raise InvalidData(f"refusing to replace {final}: it is not a Minari dataset (no "
                          f"data/{METADATA}); --overwrite replaces a Minari dataset only")


def export_minari(
    version: Version,
    dataset_id: str,
    backend: str = "arrow",
    path: str | os.PathLike | None = None,
    overwrite: bool = False,
    drop_extra: bool = False,
) -> str:
    """Write ``version`` as the Minari dataset ``dataset_id`` and return its folder.

    ``path`` is the datasets root to write under (default: Minari's, ``MINARI_DATASETS_PATH``
    or ``~/.minari/datasets``), so ``minari.load_dataset(dataset_id)`` finds it there. Spaces
    are Boxes (or a Dict of Boxes) of the stored shapes and dtypes; the env spec is the task
    card's env id, if any. An existing dataset id is refused unless ``overwrite``. Step columns
    other than ``infos_*`` have no place in a Minari dataset: they are refused, naming them,
    unless ``drop_extra`` (then the description says which were left out).
    """
    from gymnasium.envs.registration import EnvSpec
    from minari import __version__ as minari_version
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.dataset.minari_storage import MinariStorage

    if backend not in BACKENDS:
        raise InvalidData(f"unknown Minari backend {backend!r}; use one of {', '.join(BACKENDS)}")
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise InvalidData(
            f"invalid Minari dataset id {dataset_id!r}; use (namespace/)name-vN, e.g. irpo/reach-v0"
        ) from None
    unplaced = [c for c in version.spec["extra"] if not c.startswith("infos_")]
    if unplaced and not drop_extra:
        raise InvalidData(f"{version.label} has step columns {', '.join(unplaced)}, which a "
                          "Minari dataset cannot hold; pass --drop-extra to export without them "
                          "(or export parquet, which keeps them)")
    root = Path(path) if path is not None else minari_root()
    final = root / dataset_id
    _check_destination(root, final, overwrite)
    final.parent.mkdir(parents=True, exist_ok=True)
    fsutil.remove_dead_temporaries(final.parent, EXPORT_TMP)  # of exports killed mid-write
    _check_space(version, final.parent)
    tmp = final.parent / f"{EXPORT_TMP}{os.getpid()}-{uuid.uuid4().hex[:12]}"
    tmp.mkdir()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari warns about every metadata field left out
            found = minari_source(version)
            source = found[1] if found else None
            spec = (EnvSpec.from_json(source["env_spec"]) if source and source.get("env_spec")
                    else _env_spec(version.card))
            jpeg = bool(source.get("jpeg_encoding", False)) if source else False
            layout = Layout(*_spaces_out(version, source, spec, jpeg), jpeg)
            _check_writable(layout, backend)
            storage = MinariStorage.new(
                tmp / "data",
                observation_space=layout.observation_space,
                action_space=layout.action_space,
                env_spec=spec,
                data_format=backend,
                jpeg_encoding=jpeg,
            )
            extra = _metadata_out(version, dataset_id, found, minari_version)
            dropped = _arrow_dropped(version) if backend == "arrow" else []
            if dropped:
                extra["description"] += (f"; step columns {', '.join(dropped)} are not in this "
                                         "arrow export (no reset row); the hdf5 backend keeps "
                                         "them")
            if unplaced:
                extra["description"] += (f"; step columns {', '.join(unplaced)} are not in this "
                                         "export (a Minari dataset cannot hold them)")
            if source and source.get("eval_env_spec"):
                extra["eval_env_spec"] = source["eval_env_spec"]
            storage.update_metadata(extra)
            _write_episodes(storage, version, layout, backend)
        _write_namespaces(root, dataset_id)
        if final.exists():
            old = final.parent / f"{EXPORT_TMP}{os.getpid()}-old-{uuid.uuid4().hex[:12]}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            try:
                os.replace(tmp, final)
            except OSError:  # another export of the same id got there first
                raise NameExists(
                    f"Minari dataset {dataset_id!r} was just written at {final} by another "
                    "export; pick another id or pass overwrite"
                ) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return str(final)
