"""A store on object storage: a verified local cache, and commits without locks.

A store at ``s3://bucket/prefix`` holds the local store's layout as keys (``store.json``,
``segments/<sha256>.parquet``, ``versions/<id>/…``, ``refs/<name>``, …). Every command works on
a local copy of it, its *cache* (``$IRPO_CACHE_DIR``, else ``~/.cache/irpo-data``), with the
store's own code: DuckDB, the Arrow copies and the checks read verified local files only.

**Reads.** Opening lists the keys once; the refs, manifests, policy cards and files, runs,
evaluations and cards are copied into the cache when their etag changed since the last copy
(:meth:`Remote.pull`); a segment or an episodes table is downloaded when it is first read
(:class:`RemoteChecks`), and every read checks it against its sha256 exactly as a local store
checks its files: a damaged object is refused in the same words.

**Writes.** Content-addressed objects are created create-only (a key already there is done),
in an order that keeps every version whole to a reader: the segments, the version's files, its
manifest, and only then its name, a create-only ref (:meth:`Remote.claim`). An automatic name
lost to another writer is followed by the next free one; a chosen name lost keeps the version
under its id. Before its first write a process checks that the server refuses a second
create-only put of one key (:meth:`Remote.check_safe`), and refuses to write on one that does not.

**gc.** An object that nothing names is deleted only once it is older than a grace period
(:data:`DEFAULT_GRACE`); a writer that finds an object it needs older than half of it writes it
again (:data:`REFRESH_AGE`), so gc never deletes what a commit in flight is about to name.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import time
import uuid
from collections.abc import Iterable
from pathlib import Path

from irpo_data.base import fsutil
from irpo_data.base.errors import (
    InvalidData,
    NameExists,
    StorageError,
    StoreNotFound,
    UnsafeStorage,
)
from irpo_data.core.manifest import FORMAT, PLAIN_FILE, is_id
from irpo_data.core.segments import FileChecks
from irpo_data.core.storage.base import (
    AlreadyExists,
    NoSuchObject,
    ObjectInfo,
    PreconditionFailed,
    Storage,
    check_key,
    open_storage,
)

DEFAULT_GRACE = 7 * 86400.0
"""gc's default grace period on object storage, in seconds: seven days, as Delta's vacuum."""
REFRESH_AGE = DEFAULT_GRACE / 2
"""A writer rewrites an object it reuses once it is older than this (gc then waits anew)."""
PROBE = ".irpo-probe"
"""The folder of the keys that the unsafe-server probe writes (and removes)."""
DURABLE_BYTES = 1 << 20
"""Cache files smaller than this are fsynced when downloaded (refs, manifests, cards, runs)."""
MARKER = "remote.json"
"""In a cache's store folder: the URL it is the cache of (it is not a store of its own)."""

_SAFE: set[tuple[str, str, str]] = set()
"""The servers this process probed and found safe: (backend, URL, endpoint)."""

REF_FOLDERS = ("refs", "refs/policies", "refs/runs")
RECORD_FOLDERS = ("runs", "evals", "cards")
CONTENT_FOLDERS = ("segments", "versions", "policies")
STORE_FOLDERS = ("segments", "versions", "refs", "refs/policies", "refs/runs", "policies", "runs",
                 "evals", "cards", "cache")


class RefTaken(NameExists):
    """A create-only ref lost to another writer; ``holder`` is the id the ref names."""

    def __init__(self, message: str, holder: str):
        super().__init__(message)
        self.holder = holder


def cache_root() -> Path:
    """Where the caches of stores on object storage live: ``$IRPO_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/irpo-data``, else ``~/.cache/irpo-data``."""
    if os.environ.get("IRPO_CACHE_DIR"):
        return Path(os.environ["IRPO_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "irpo-data"


def cache_folder(storage: Storage) -> Path:
    """The cache of the store at ``storage``: one folder per URL and endpoint."""
    where = storage.url + " " + str(getattr(storage, "endpoint", ""))
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", storage.url.split("://", 1)[-1]).strip("-")[:60]
    return cache_root() / "stores" / f"{slug}-{hashlib.sha256(where.encode()).hexdigest()[:12]}"


def open_remote(url: str, create: bool = False) -> Remote:
    """The store at ``url`` (``create``: made first when the prefix is empty), its cache
    brought up to date."""
    storage = open_storage(url)
    remote = Remote(storage, cache_folder(storage))
    if create:
        remote.create()
    remote.pull()
    return remote


class _Index:
    """key -> the etag of the object whose bytes the cache holds (or that this cache wrote):
    a copy is fetched again only when the object's etag is another."""

    def __init__(self, path: Path):
        self.path = path
        self.etags: dict[str, str] = self._read()
        self._changed: dict[str, str | None] = {}

    def _read(self) -> dict[str, str]:
        try:
            data = fsutil.parse_json(self.path.read_bytes())
        except (OSError, ValueError):
            return {}
        return {k: v for k, v in data.items() if isinstance(v, str)} if isinstance(data, dict) \
            else {}

    def get(self, key: str) -> str | None:
        return self.etags.get(key)

    def set(self, key: str, etag: str | None) -> None:
        if etag is None:
            self.etags.pop(key, None)
        else:
            self.etags[key] = etag
        self._changed[key] = etag

    def flush(self) -> None:
        """Write the changes, merged into what other processes wrote meanwhile."""
        if not self._changed:
            return
        with fsutil.file_lock(self.path.with_name("index.lock")):
            merged = self._read()
            for key, etag in self._changed.items():
                if etag is None:
                    merged.pop(key, None)
                else:
                    merged[key] = etag
            fsutil.write_atomic(self.path, json.dumps(merged, sort_keys=True).encode())
        self.etags, self._changed = merged, {}


class Remote:
    """The store at ``storage`` and its cache in ``folder`` (the store's code runs on
    ``folder/store``)."""

    def __init__(self, storage: Storage, folder: Path):
        self.storage, self.url = storage, storage.url
        self.folder = Path(folder)
        self.root = self.folder / "store"
        self.index = _Index(self.folder / "index.json")
        self.listing: dict[str, ObjectInfo] = {}

    def __repr__(self) -> str:
        return f"Remote({self.url!r}, cache={str(self.folder)!r})"

    # -- making and opening -----------------------------------------------------------------

    def create(self) -> None:
        """Make the store at an empty prefix (nothing to do where one is already)."""
        keys = [i.key for i in self.storage.list() if not i.key.startswith(PROBE + "/")]
        if "store.json" in keys:
            return
        if keys:
            raise StoreNotFound(f"{self.url} holds {len(keys)} objects and is not an irpo-data "
                                "store; pick an empty prefix")
        self.check_safe()
        with contextlib.suppress(AlreadyExists):  # another writer made it at the same moment
            self.storage.put_new("store.json", json.dumps({"format": FORMAT}).encode())

    def pull(self, prefixes: Iterable[str] | None = None, locked: bool = False) -> None:
        """List the store (or only the keys under ``prefixes``) and bring the cache's small
        files up to date: refs, the manifests and policies they name, runs, evaluations and
        cards. A local ref that the store no longer has is removed. ``locked``: the caller
        holds the cache's naming lock already."""
        if prefixes is None:
            listing = {i.key: i for i in self.storage.list() if _plain(i.key)}
            if "store.json" not in listing:
                raise StoreNotFound(f"{self.url} is not an irpo-data store (no store.json); "
                                    f"run `irpo-data init {self.url}`")
            self.listing = listing
        else:
            for prefix in prefixes:
                for key in [k for k in self.listing if k.startswith(prefix)]:
                    del self.listing[key]
                self.listing.update({i.key: i for i in self.storage.list(prefix)
                                     if _plain(i.key)})
        self._make_folders()
        with contextlib.nullcontext() if locked else fsutil.file_lock(self.root / "lock"):
            if prefixes is None:
                self._mirror("store.json")
                self._check_format()
            self._mirror_refs()
            for key in [k for k in self.listing if _record(k)]:
                self._mirror(key)
            self._mirror_named()
        self.index.flush()

    def _make_folders(self) -> None:
        for sub in STORE_FOLDERS:
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        marker = self.root / MARKER
        if not marker.is_file():
            fsutil.write_atomic(marker, json.dumps({"url": self.url}).encode())

    def _check_format(self) -> None:
        try:
            fmt = fsutil.parse_json((self.root / "store.json").read_bytes()).get("format")
        except (OSError, ValueError, AttributeError):
            raise StoreNotFound(f"{self.url}/store.json is unreadable; this is not a usable "
                                "store") from None
        if fmt != FORMAT:
            raise StoreNotFound(f"{self.url} has store format {fmt}; this irpo-data reads "
                                f"format {FORMAT}")

    def _mirror_refs(self) -> None:
        for folder in REF_FOLDERS:
            local = self.root / folder
            for entry in _files(local):
                key = f"{folder}/{entry}"
                if key not in self.listing and not entry.startswith(fsutil.TMP_PREFIX):
                    (local / entry).unlink(missing_ok=True)  # removed from the store
                    self.index.set(key, None)
        for key in self.listing:
            if _ref(key):
                self._mirror(key)

    def _mirror_named(self) -> None:
        """The manifests of the named versions; the cards and files of the named policies."""
        for vid in self._named("refs"):
            self._mirror(f"versions/{vid}/manifest.json")
        for pid in self._named("refs/policies"):
            self._mirror(f"policies/{pid}/card.json")
            for name in _card_files(self.root / "policies" / pid / "card.json"):
                self._mirror(f"policies/{pid}/{name}")

    def _named(self, folder: str) -> list[str]:
        out = []
        for entry in _files(self.root / folder):
            with contextlib.suppress(OSError):
                target = (self.root / folder / entry).read_bytes()[:65].decode("ascii", "replace")
                if is_id(target):
                    out.append(target)
        return sorted(set(out))

    def _mirror(self, key: str) -> None:
        """Copy ``key`` into the cache unless the copy there is of the same etag."""
        info = self.listing.get(key)
        path = self.root / key
        if info is None or (self.index.get(key) == info.etag and path.is_file()):
            return
        self.download(key, path)

    def download(self, key: str, path: Path) -> bool:
        """The object at ``key``, as it is, into the cache file ``path`` (through a temporary
        file and a rename; small files fsynced too, as a torn ref would be read as it is, while
        a torn large file fails its sha256 and is fetched again); False when the store has no
        such object."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = fsutil.tmp_path(path.parent)
        try:
            info = self.storage.get_to(key, tmp)
            if info.size < DURABLE_BYTES:
                fsutil.publish(tmp, path)
            else:
                os.replace(tmp, path)
        except NoSuchObject:
            self.listing.pop(key, None)
            return False
        finally:
            tmp.unlink(missing_ok=True)
        self.listing[key] = info
        self.index.set(key, info.etag)
        return True

    # -- reads through the cache --------------------------------------------------------------

    def key_of(self, path: Path) -> str | None:
        """The key of a cache file of a version, segment or policy (else None)."""
        try:
            rel = Path(path).relative_to(self.root).as_posix()
        except ValueError:
            return None
        return rel if rel.split("/", 1)[0] in CONTENT_FOLDERS else None

    def ensure(self, key: str, fetch: bool = True) -> str | None:
        """Bring the cache's copy of ``key`` up to the store's object: downloaded when missing
        (``fetch`` False: only looked up) or when the object's etag is not the copy's. Returns
        why the copy is not the store's object (None when it is, or when it is not known
        here)."""
        path = self.root / key
        info = self.listing.get(key) or self._head(key)
        if info is None:
            return f"missing from {self.url}" if os.path.lexists(path) else None
        if os.path.lexists(path) and self.index.get(key) == info.etag:
            return None
        if not fetch and not os.path.lexists(path):
            return None
        if os.path.islink(path):
            return None  # the checks refuse a symlink; nothing replaces it
        self.download(key, path)
        self.index.flush()
        return None

    def _head(self, key: str) -> ObjectInfo | None:
        """A key written since the listing (a ref names it, so it is there)."""
        try:
            info = self.storage.head(key)
        except NoSuchObject:
            return None
        self.listing[key] = info
        return info

    def has(self, key: str) -> bool:
        return key in self.listing or self._head(key) is not None

    # -- writes -------------------------------------------------------------------------------

    def check_safe(self) -> None:
        """Refuse to write to a server that accepts a second create-only put of one key (it
        ignores ``If-None-Match``): names and commits without locks rest on that refusal.
        Checked once per process and server, before its first write."""
        server = (type(self.storage).__qualname__, self.url,
                  str(getattr(self.storage, "endpoint", "")))
        if server in _SAFE:
            return
        key = f"{PROBE}/{uuid.uuid4().hex}"
        self.storage.put_new(key, b"first")
        try:
            self.storage.put_new(key, b"second")
            accepted = True
        except AlreadyExists:
            accepted = False
        finally:
            self.storage.delete(key)
        if accepted:
            raise UnsafeStorage(f"{self.url} accepted a second create-only put of one key (it "
                                "ignores If-None-Match), so two writers could take one name: "
                                "refusing to write; use a server with conditional writes")
        _SAFE.add(server)

    def publish(self, files: Iterable[tuple[str, Path]]) -> None:
        """Create each key from its local file, in the order given, create-only: a key that is
        there already is done (rewritten when older than :data:`REFRESH_AGE`, or when its size
        is not the file's: a damaged object of content-addressed bytes)."""
        self.check_safe()
        try:
            for key, path in files:
                info = self.listing.get(key)
                if not path.is_file():  # a file this cache never read: the store must hold it
                    if info is None and self._head(key) is None:
                        raise StorageError(f"{key} is neither in this cache nor in {self.url}; "
                                           "nothing was named")
                    continue
                if info is None:
                    try:
                        info = self.storage.put_new(key, path)
                    except AlreadyExists:
                        info = self.storage.head(key)
                if time.time() - info.mtime > REFRESH_AGE or info.size != path.stat().st_size:
                    info = self._rewrite(key, path, info)
                self.listing[key] = info
                self.index.set(key, info.etag)
        finally:
            self.index.flush()

    def _rewrite(self, key: str, path: Path, seen: ObjectInfo) -> ObjectInfo:
        try:
            return self.storage.put_if_match(key, path, seen.etag)
        except PreconditionFailed:  # another writer wrote it anew meanwhile: as good
            return self.storage.head(key)
        except NoSuchObject:  # gc took it meanwhile
            return self.storage.put_new(key, path)

    def publish_version(self, folder: Path, vid: str, segments: Iterable[str],
                        files: Iterable[str]) -> None:
        """A version's objects, whole before its name: its segments (from the cache), the
        files of the version folder ``folder``, its manifest last."""
        order = [(f"segments/{s}.parquet", self.root / "segments" / f"{s}.parquet")
                 for s in segments]
        order += [(f"versions/{vid}/{f}", folder / f) for f in sorted(files)
                  if f != "manifest.json"]
        self.publish([*order, (f"versions/{vid}/manifest.json", folder / "manifest.json")])

    def publish_policy(self, folder: Path, pid: str) -> None:
        """A policy's files from ``folder``, its card last."""
        names = sorted(p.name for p in folder.iterdir() if p.name != "card.json")
        self.publish([*((f"policies/{pid}/{n}", folder / n) for n in names),
                      (f"policies/{pid}/card.json", folder / "card.json")])

    def keep(self, key: str, path: Path, what: str | None = None) -> None:
        """Create ``key`` from the cache file ``path``, create-only: one already there is done,
        unless ``what`` names a record that must hold the same bytes (a card): then one clear
        error, and nothing is replaced."""
        self.check_safe()
        try:
            info = self.storage.put_new(key, path)
        except AlreadyExists:
            if what is not None and self.storage.get(key) != path.read_bytes():
                raise InvalidData(f"{what} was kept in {self.url} by another writer, with other "
                                  "content; nothing was replaced") from None
            info = self.storage.head(key)
        self.listing[key] = info
        self.index.set(key, info.etag)
        self.index.flush()

    def claim(self, key: str, target: str) -> None:
        """Create the ref ``key`` naming ``target``; :class:`RefTaken` when another writer
        holds it for another target (one that names the same target is no conflict)."""
        self.check_safe()
        data = target.encode()
        try:
            info = self.storage.put_new(key, data)
        except AlreadyExists:
            held = self.storage.get(key)
            if held != data:
                holder = held[:64].decode("ascii", "replace")
                raise RefTaken(f"{key.rsplit('/', 1)[-1]!r} was just taken by another writer "
                               f"(it names {holder[:12]})", holder) from None
            info = self.storage.head(key)
        self.listing[key] = info
        self.index.set(key, info.etag)
        self.index.flush()

    def release(self, key: str) -> None:
        """Remove the ref ``key``."""
        self.check_safe()
        self.storage.delete(key)
        self.listing.pop(key, None)
        self.index.set(key, None)
        self.index.flush()

    def put_record(self, key: str, path: Path, create: bool = False) -> None:
        """Write a record from the cache file ``path``: created (``create``: :class:`AlreadyExists`
        when there) or replaced only if it is still the object this cache last read or wrote
        (a compare-and-swap); another writer's change in between is one clear error."""
        self.check_safe()
        seen = self.index.get(key)
        try:
            if create or seen is None:
                info = self.storage.put_new(key, path)
            else:
                info = self.storage.put_if_match(key, path, seen)
        except (PreconditionFailed, NoSuchObject):
            raise StorageError(f"{self.url}/{key} was changed by another writer since this "
                               "process read it; nothing was overwritten") from None
        except AlreadyExists:
            if create:
                raise
            raise StorageError(f"{self.url}/{key} was made by another writer since this "
                               "process looked; nothing was overwritten") from None
        self.listing[key] = info
        self.index.set(key, info.etag)
        self.index.flush()

    # -- gc -----------------------------------------------------------------------------------

    def unreferenced(self, versions: set[str], segments: set[str], policies: set[str]
                     ) -> list[ObjectInfo]:
        """The objects of the listing that no named version or policy uses (in the folders of
        content only: refs, runs, evaluations, cards and keys of other layouts are kept)."""
        out = []
        for key, info in sorted(self.listing.items()):
            top, _, rest = key.partition("/")
            owner = rest.split("/", 1)[0]
            if top == "segments":
                keep = rest.endswith(".parquet") and rest[:-8] in segments
            elif top in ("versions", "policies"):
                keep = owner in (versions if top == "versions" else policies)
            elif top == PROBE:
                keep = False
            else:
                keep = True
            if not keep:
                out.append(info)
        return out

    def collect(self, versions: set[str], segments: set[str], policies: set[str],
                grace: float) -> list[str]:
        """Delete the unreferenced objects older than ``grace`` seconds and abort the multipart
        uploads begun before then; returns what went, as URLs."""
        if not grace >= 0:
            raise InvalidData(f"a grace period of {grace} s; give a number of seconds >= 0")
        self.check_safe()
        now, removed = time.time(), []
        for info in self.unreferenced(versions, segments, policies):
            if now - info.mtime >= grace:
                self.storage.delete(info.key)
                self.listing.pop(info.key, None)
                self.index.set(info.key, None)
                removed.append(f"{self.url}/{info.key}")
        for upload in self.storage.uploads():
            if now - upload.initiated >= grace:
                self.storage.abort(upload)
                removed.append(f"{self.url}/{upload.key} (an unfinished upload)")
        self.index.flush()
        return removed


class RemoteChecks(FileChecks):
    """:class:`~irpo_data.core.segments.FileChecks` of a cache: a file of a version, segment or
    policy is downloaded when missing or when the store's object changed, then checked as a
    local file is (so a damaged object is refused in the same words)."""

    def __init__(self, root: Path, remote: Remote):
        super().__init__(root)
        self.remote = remote
        self._fetched_again: set[str] = set()

    def problem(self, path: Path, sha: str, full: bool = False, known_only: bool = False,
                vouched_only: bool = False) -> str | None:
        key = self.remote.key_of(path)
        if key is None:  # the cache's own derived files (Arrow copies, stamps)
            return super().problem(path, sha, full, known_only, vouched_only)
        why = self.remote.ensure(key, fetch=not known_only)
        if known_only and not os.path.lexists(path) and self.remote.has(key):
            return None  # in the store, read (and checked) when first needed
        local = super().problem(path, sha, full, known_only, vouched_only)
        if local is not None and os.path.lexists(path) and not os.path.islink(path) and \
                key not in self._fetched_again and self.remote.has(key):
            self._fetched_again.add(key)  # a torn copy, or an object repaired since: once
            self.remote.download(key, path)
            self.remote.index.flush()
            local = super().problem(path, sha, full, known_only, vouched_only)
        return local if local is not None or not full else why


# -- keys -------------------------------------------------------------------------------------


def _plain(key: str) -> bool:
    try:
        check_key(key)
    except InvalidData:
        return False
    return not any(p.startswith(fsutil.TMP_PREFIX) for p in key.split("/"))


def _ref(key: str) -> bool:
    folder, _, name = key.rpartition("/")
    return folder in REF_FOLDERS and bool(name) and not (folder == "refs" and name in
                                                           ("policies", "runs"))


def _record(key: str) -> bool:
    folder, _, name = key.rpartition("/")
    return folder in RECORD_FOLDERS and bool(name)


def _files(folder: Path) -> list[str]:
    try:
        with os.scandir(folder) as it:
            return sorted(e.name for e in it if e.is_file(follow_symlinks=False))
    except (FileNotFoundError, NotADirectoryError):
        return []


def _card_files(card: Path) -> list[str]:
    """The file names a policy card lists (plain names only; none from a damaged card)."""
    try:
        files = fsutil.parse_json(card.read_bytes()).get("files")
    except (OSError, ValueError, AttributeError):
        return []
    if not isinstance(files, dict):
        return []
    return sorted(n for n in files if isinstance(n, str) and PLAIN_FILE.fullmatch(n))
