"""The store on disk: segments, versions, refs, atomic commits, verify and gc.

::

    irpo-store/
      store.json                      {"format": 1}
      lock, gc.lock                   flock files: naming/refs (short), gc vs. writers
      segments/<sha256>.parquet       immutable steps, one file per ingest, named by its checksum
      cache/<sha256>.arrow(.sha256)   derived uncompressed Arrow IPC copy, memory-mapped by loads
      versions/<id>/manifest.json     what the version is and where it came from
      versions/<id>/episodes.parquet  one row per episode: where its steps are, and its metrics
      refs/<name>                     a name -> version id (v1, v2 … in order; tags)
      policies/<id>/                  policy artifacts with their card
      runs/<id>.json                  a cycle's steps

A version's id is the sha256 of its manifest's content (episodes file checksum, segments, schema,
task, operation, parents), so a pinned id names the same bytes forever. A commit writes the
segment, then the version folder, then the ref, each under a temporary name, fsynced and renamed:
a version exists for users once its ref does.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from irpo_data import fsutil
from irpo_data.episode import Episode
from irpo_data.errors import (
    AmbiguousVersion,
    InvalidData,
    NameExists,
    StoreNotFound,
    VersionNotFound,
)
from irpo_data.goals import TaskCard, load_task
from irpo_data.version import Version

FORMAT = 1
DEFAULT_STORE = "irpo-store"
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_.\-]{0,63}$")
AUTO_NAME_RE = re.compile(r"^v(\d+)$")
MIN_PREFIX = 4
RESERVED_NAMES = ("policies",)  # refs/policies/ holds the policies' names


def code_version() -> str:
    try:
        from importlib.metadata import version

        return version("irpo-data")
    except Exception:  # noqa: BLE001 - running from a bare checkout
        return "unknown"


def resolve_store_path(path: str | os.PathLike | None = None) -> Path:
    """Explicit argument, then ``IRPO_STORE``, then ``./irpo-store``. No side effects."""
    if path is not None:
        return Path(path)
    return Path(os.environ.get("IRPO_STORE") or DEFAULT_STORE)


def init_store(path: str | os.PathLike | None = None) -> Store:
    """Create a store (idempotent on an existing store; refuses a non-empty other folder)."""
    root = resolve_store_path(path)
    if (root / "store.json").is_file():
        return open_store(root)
    if root.exists() and any(root.iterdir()):
        raise StoreNotFound(f"{root} exists and is not an irpo-data store; pick an empty folder")
    for sub in ("segments", "versions", "refs", "refs/policies", "policies", "runs", "cache"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    fsutil.write_atomic(root / "store.json", json.dumps({"format": FORMAT}).encode())
    return Store(root)


def open_store(path: str | os.PathLike | None = None) -> Store:
    root = resolve_store_path(path)
    meta = root / "store.json"
    if not meta.is_file():
        raise StoreNotFound(
            f"{root} is not an irpo-data store (no store.json); run `irpo-data init --store {root}`"
        )
    try:
        fmt = json.loads(meta.read_text()).get("format")
    except (ValueError, AttributeError, UnicodeDecodeError):
        raise StoreNotFound(f"{meta} is unreadable; this folder is not a usable store") from None
    if fmt != FORMAT:
        raise StoreNotFound(f"{root} has store format {fmt}; this irpo-data reads format {FORMAT}")
    return Store(root)


@dataclass
class VerifyReport:
    checked: int = 0
    problems: list[str] = field(default_factory=list)
    leftovers: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


class Store:
    def __init__(self, root: Path):
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"Store({str(self.root)!r})"

    # -- names and lookup -------------------------------------------------------------------

    def refs(self) -> dict[str, str]:
        """Every name -> version id."""
        folder = self.root / "refs"
        return {p.name: p.read_text().strip() for p in sorted(folder.iterdir())
                if p.is_file() and not p.name.startswith(fsutil.TMP_PREFIX)}

    def names_of(self, version_id: str) -> list[str]:
        """A version's names, v-names first (one read of ``refs/``)."""
        return self.name_index(policies=False).get(version_id, [])

    def name_index(self, policies: bool = True) -> dict[str, list[str]]:
        """Every named id -> its names in display order (v-names first), versions and (with
        ``policies``) policies, from one read of ``refs/``: for commands that label many ids.
        (Versions and policies name in their own folders, so one name may be both.)"""
        index: dict[str, list[str]] = {}
        for refs in (self.refs(), self.policies.refs() if policies else {}):
            for name, target in refs.items():
                index.setdefault(target, []).append(name)
        for names in index.values():
            names.sort(key=lambda n: (AUTO_NAME_RE.match(n) is None, _natural(n)))
        return index

    def version_ids(self) -> list[str]:
        return sorted(p.name for p in (self.root / "versions").iterdir()
                      if (p / "manifest.json").is_file())

    def resolve(self, ref: str) -> str:
        """A name, a full id or an unambiguous id prefix (≥ 4 characters) -> the version id."""
        refs = self.refs()
        if ref in refs:
            return refs[ref]
        committed = set(refs.values())
        if ref in committed:
            return ref
        hits = sorted(i for i in committed if len(ref) >= MIN_PREFIX and i.startswith(ref))
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            listed = ", ".join(f"{h[:12]} ({', '.join(self.names_of(h))})" for h in hits)
            raise AmbiguousVersion(f"version prefix {ref!r} is ambiguous: {listed}")
        known = ", ".join(refs) or "none yet"
        raise VersionNotFound(f"no version {ref!r} in {self.root}; known names: {known}")

    def get(self, ref: str) -> Version:
        return self._load(self.resolve(ref), ref)

    def _load(self, vid: str, ref: str, names: list[str] | None = None) -> Version:
        path = self.root / "versions" / vid / "manifest.json"
        try:
            manifest = json.loads(path.read_text())
        except FileNotFoundError:
            raise VersionNotFound(
                f"version {ref!r} ({vid[:12]}) has no manifest; run verify") from None
        except (ValueError, UnicodeDecodeError):
            raise VersionNotFound(
                f"the manifest of version {ref!r} ({vid[:12]}) is unreadable; run verify"
            ) from None
        return Version(self, vid, manifest, None if names is None else tuple(names))

    def list_versions(self) -> list[Version]:
        """Committed versions, oldest first, with their names as ``refs/`` had them (read once)."""
        index = self.name_index(policies=False)
        versions = [self._load(i, i, index[i]) for i in index]
        return sorted(versions, key=lambda v: (v.manifest.get("created", ""), v.id))

    def task_card(self, version: Version) -> TaskCard | None:
        return load_task(version.task) if version.task else None

    # -- writing ----------------------------------------------------------------------------

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Held (shared) by every writer for its whole write, so gc never removes its files."""
        with fsutil.file_lock(self.root / "gc.lock", shared=True):
            yield

    def ingest(
        self,
        episodes: Sequence[Episode],
        *,
        task: str | None,
        op: str,
        params: dict[str, Any] | None = None,
        parents: Sequence[str] = (),
        source: str | None = None,
        name: str | None = None,
        allow_nan: bool = False,
    ) -> Version:
        """Validate ``episodes``, write them as one segment and commit one new version.

        ``source`` is what each episode records as its producer (``policy:<id>``,
        ``demonstrator:pid``, ``import:<file>``); ``op``/``params`` go to the manifest's lineage.
        """
        from irpo_data.ingest import prepare

        self._check_new_name(name)
        card = load_task(task) if task else None
        prepared = prepare(episodes, card, source or op, allow_nan=allow_nan)
        with self.writing():
            segment = self.write_segment(prepared.steps)
            n = prepared.episodes.num_rows
            table = prepared.episodes.set_column(
                1, "segment", pa.array([segment] * n, pa.string())
            )
            return self.commit(table, spec=prepared.spec, task=task, op=op, params=params,
                               parents=parents, name=name)

    def write_segment(self, steps: pa.Table) -> str:
        """Write steps as a content-addressed Parquet file; returns its sha256."""
        folder = self.root / "segments"
        tmp = fsutil.tmp_path(folder, ".parquet")
        pq.write_table(steps, tmp, compression="zstd", compression_level=1,
                       use_dictionary=["episode_uid"])
        sha = fsutil.sha256_file(tmp)
        final = folder / f"{sha}.parquet"
        if final.exists():
            tmp.unlink()
        else:
            fsutil.publish(tmp, final)
        return sha  # the Arrow copy is made by the first load that needs it

    def commit(
        self,
        episodes: pa.Table,
        *,
        spec: dict[str, Any],
        task: str | None,
        op: str,
        params: dict[str, Any] | None = None,
        parents: Sequence[str] = (),
        name: str | None = None,
        extra: dict[str, Any] | None = None,
    ) -> Version:
        """Commit an episodes table over existing segments as a new version named ``name``."""
        self._check_new_name(name)
        if episodes.num_rows == 0:
            raise InvalidData("refusing to commit a version with no episodes")
        with self.writing():
            return self._commit(episodes, spec, task, op, params, parents, name, extra)

    def _commit(self, episodes, spec, task, op, params, parents, name, extra) -> Version:
        tmp = fsutil.tmp_path(self.root / "versions")
        tmp.mkdir()
        try:
            pq.write_table(episodes, tmp / "episodes.parquet", compression="zstd")
            lengths = episodes.column("length").to_numpy()
            core = {
                "format": FORMAT,
                "task": task,
                "op": {"kind": op, "params": params or {}},
                "parents": list(parents),
                "schema": spec,
                "grid": grid_meta(task),
                "episodes": episodes.num_rows,
                "steps": int(lengths.sum()),
                "segments": sorted(set(episodes.column("segment").to_pylist())),
                "files": {"episodes.parquet": fsutil.sha256_file(tmp / "episodes.parquet")},
                **(extra or {}),
            }
            vid = version_id(core)
            manifest = {"id": vid, **core, "created": _now(), "code_version": code_version()}
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
            final = self.root / "versions" / vid
            with fsutil.file_lock(self.root / "lock"):
                complete = all((final / f).is_file() for f in ("manifest.json", "episodes.parquet"))
                if complete:  # the same content, committed before
                    shutil.rmtree(tmp)
                else:
                    if final.exists():  # an incomplete folder of this id: never reuse it
                        shutil.rmtree(final)
                    fsutil.publish(tmp, final)
                self._write_ref(name or self._next_auto_name(), vid, new=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return self.get(vid)

    def tag(self, ref: str, name: str) -> Version:
        """Give version ``ref`` a second name. Names are never moved."""
        vid = self.resolve(ref)
        self._check_new_name(name)
        if AUTO_NAME_RE.match(name):
            raise InvalidData(f"{name!r}: v-names are assigned automatically; pick another tag")
        with fsutil.file_lock(self.root / "lock"):
            self._write_ref(name, vid, new=True)
        return self.get(vid)

    def _check_new_name(self, name: str | None) -> None:
        if name is None:
            return
        if not NAME_RE.match(name) or name in RESERVED_NAMES:
            raise InvalidData(
                f"invalid name {name!r}: use a letter, then letters, digits, '_', '.' or '-' "
                f"(not {', '.join(RESERVED_NAMES)})"
            )
        if (self.root / "refs" / name).exists():
            raise NameExists(
                f"name {name!r} already names version {self.resolve(name)[:12]}; pick another"
            )

    def _write_ref(self, name: str, vid: str, new: bool) -> None:
        path = self.root / "refs" / name
        if new and path.exists():
            raise NameExists(f"name {name!r} already names version {self.resolve(name)[:12]}")
        fsutil.write_atomic(path, vid.encode())

    def _next_auto_name(self) -> str:
        numbers = [int(m.group(1)) for n in self.refs() if (m := AUTO_NAME_RE.match(n))]
        return f"v{max(numbers, default=0) + 1}"

    # -- the loader's Arrow copies ------------------------------------------------------------

    def segment_path(self, segment: str) -> Path:
        return self.root / "segments" / f"{segment}.parquet"

    def cache_path(self, segment: str) -> Path:
        return self.root / "cache" / f"{segment}.arrow"

    def segment_table(self, segment: str) -> pa.Table:
        """A segment's steps, memory-mapped from its Arrow copy (made from the Parquet if gone)."""
        path = self.cache_path(segment)
        try:
            with self.writing():  # gc neither drops the copy being made nor the one being mapped
                if not path.is_file():
                    self._write_cache(segment, pq.read_table(self.segment_path(segment)))
                return ipc.open_file(pa.memory_map(str(path))).read_all()
        except OSError:  # a read-only store: read the Parquet itself
            return pq.read_table(self.segment_path(segment))

    def _write_cache(self, segment: str, steps: pa.Table) -> None:
        folder = self.root / "cache"
        folder.mkdir(exist_ok=True)
        final = folder / f"{segment}.arrow"
        if final.exists():
            return
        tmp = fsutil.tmp_path(folder, ".arrow")
        with pa.OSFile(str(tmp), "wb") as sink, ipc.new_file(sink, steps.schema) as writer:
            writer.write_table(steps.combine_chunks())
        fsutil.write_atomic(folder / f"{segment}.arrow.sha256", fsutil.sha256_file(tmp).encode())
        fsutil.publish(tmp, final)

    # -- integrity ----------------------------------------------------------------------------

    def verify(self) -> VerifyReport:
        from irpo_data.integrity import verify

        return verify(self)

    def gc(self, drop_cache: bool = False) -> list[str]:
        from irpo_data.integrity import gc

        return gc(self, drop_cache=drop_cache)

    # -- the operations of the other modules --------------------------------------------------

    @property
    def policies(self):
        """The store's policies (:class:`irpo_data.policies.PolicyRegistry`)."""
        from irpo_data.policies import PolicyRegistry

        return PolicyRegistry(self)

    def sql(self, query: str, limits=None) -> pa.Table:
        """``query`` (one SELECT) over the store's views, within ``limits``
        (:class:`irpo_data.sandbox.QueryLimits`; default 60 s and 2 GB)."""
        from irpo_data.query import run_sql
        from irpo_data.sandbox import DEFAULT_LIMITS

        return run_sql(self, query, limits or DEFAULT_LIMITS)

    def boost(self, base: str, new: str, f: str | None = None, key: str | None = None,
              name: str | None = None) -> Version:
        from irpo_data.boost import boost

        return boost(self, base, new, f=f, key=key, name=name)

    def import_minari(self, dataset: str, task: str | None = None, name: str | None = None,
                      allow_nan: bool = False) -> Version:
        from irpo_data.interop.minari import import_minari

        return import_minari(self, dataset, task=task, name=name, allow_nan=allow_nan)

    def import_d4rl(self, path: str | os.PathLike, task: str | None = None,
                    name: str | None = None, allow_nan: bool = False) -> Version:
        from irpo_data.interop.d4rl import import_d4rl

        return import_d4rl(self, path, task=task, name=name, allow_nan=allow_nan)


def grid_meta(task: str | None) -> dict[str, Any] | None:
    """The task's goal grid as the manifest records it (boost refuses versions whose differ)."""
    card = load_task(task) if task else None
    if card is None or card.grid is None:
        return None
    axes = [[a.name, a.start, a.step, a.count] for a in card.grid.axes]
    return {"size": card.grid.size, "axes": axes}


def version_id(core: dict[str, Any]) -> str:
    """The id of a version: sha256 of its manifest's content, canonically serialised."""
    import hashlib

    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def _natural(name: str) -> tuple:
    m = AUTO_NAME_RE.match(name)
    return (int(m.group(1)), "") if m else (0, name)
