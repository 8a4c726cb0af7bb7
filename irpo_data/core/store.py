"""The storage core: the store's folders, names, versions and commits, and nothing above them.

::

    irpo-store/
      store.json                      {"format": 1}
      lock, gc.lock                   flock files: naming/refs (short), gc vs. writers
      segments/<sha256>.parquet       immutable steps, one file per ingest, named by its checksum
      cache/                          derived Arrow copies and check stamps (:mod:`segments`)
      versions/<id>/manifest.json     what the version is and where it came from (:mod:`manifest`)
      versions/<id>/episodes.parquet  one row per episode: where its steps are, and its metrics
      refs/<name>                     a name -> version id (:mod:`refs`)
      policies/<id>/                  policy artifacts with their card (:mod:`policies`)
      runs/<id>.json                  a cycle's steps

A version's id is the sha256 of its manifest's content, so a pinned id names the same bytes
forever, and every read checks that it does (:mod:`segments`). A commit writes the segment, then
the version folder, then the ref, each under a temporary name, fsynced and renamed: a version
exists for users once its ref does. Committing content that is already there returns the version
that holds it and adds a name only when asked to.

A store on object storage (``s3://bucket/prefix``) runs this same code on a local, verified
cache of it (:mod:`irpo_data.core.remote`): each commit step above then also goes there, the
objects create-only and the name last, as a create-only ref.

Every method that takes a version accepts a name, a full id, an id prefix or a :class:`Version`.
The operations (boost, sql, stats, …) take a :class:`StoreCore` as their argument;
:class:`irpo_data.store.Store` is the front door that adds one method per operation.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irpo_data.base import fsutil
from irpo_data.base.errors import (
    Ambiguous,
    AmbiguousVersion,
    Corrupted,
    InvalidData,
    NameExists,
    NotFound,
    RunNotFound,
    StoreNotFound,
    VersionNotFound,
)
from irpo_data.base.lazy import LazyModule
from irpo_data.core.manifest import FORMAT, ManifestDamaged, build, grid_meta, is_id, read_manifest
from irpo_data.core.policies import PolicyRegistry
from irpo_data.core.refs import RefScan, RefTable, is_run_id, known, merged_index
from irpo_data.core.remote import MARKER, Remote, RemoteChecks
from irpo_data.core.segments import FileChecks, Segments, corrupted
from irpo_data.core.version import Version
from irpo_data.task.card import (
    TaskCard,
    add_card,
    card_of_bytes,
    card_text,
    load_task,
    read_card,
    read_card_bytes,
    use_cards_in,
)

if TYPE_CHECKING:
    from irpo_data.core.episode import Episode

pa = LazyModule("pyarrow")
pc = LazyModule("pyarrow.compute")
pq = LazyModule("pyarrow.parquet")

DEFAULT_STORE = "irpo-store"


def resolve_store_path(path: str | os.PathLike | None = None) -> Path:
    """Explicit argument, then ``IRPO_STORE``, then ``./irpo-store``. No side effects."""
    if path is not None:
        return Path(path)
    return Path(os.environ.get("IRPO_STORE") or DEFAULT_STORE)


def create_store_folder(path: str | os.PathLike | None = None) -> Path:
    """Create a store's folders (idempotent on an existing store; refuses a non-empty other
    folder) and return its root."""
    root = resolve_store_path(path)
    if (root / "store.json").is_file():
        return check_store_folder(root)
    if root.exists() and any(root.iterdir()):
        raise StoreNotFound(f"{root} exists and is not an irpo-data store; pick an empty folder")
    for sub in ("segments", "versions", "refs", "refs/policies", "policies", "runs", "cache"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    fsutil.write_atomic(root / "store.json", json.dumps({"format": FORMAT}).encode())
    return root


def check_store_folder(path: str | os.PathLike | None = None) -> Path:
    """The root of an existing store of this format, else one clear :class:`StoreNotFound`."""
    root = resolve_store_path(path)
    meta = root / "store.json"
    if (root / MARKER).is_file():
        raise StoreNotFound(f"{root} is the local cache of a store on object storage, not a store "
                            f"of its own; open the store by its URL ({_cached_url(root)})")
    if not meta.is_file():
        raise StoreNotFound(
            f"{root} is not an irpo-data store (no store.json); run `irpo-data init --store {root}`"
        )
    try:
        fmt = fsutil.parse_json(meta.read_text()).get("format")
    except (ValueError, AttributeError, UnicodeDecodeError):
        raise StoreNotFound(f"{meta} is unreadable; this folder is not a usable store") from None
    if fmt != FORMAT:
        raise StoreNotFound(f"{root} has store format {fmt}; this irpo-data reads format {FORMAT}")
    return root


def _cached_url(root: Path) -> str:
    try:
        return str(fsutil.parse_json((root / MARKER).read_bytes())["url"])
    except (OSError, ValueError, KeyError, TypeError):
        return "named in its remote.json"


def write_episodes(episodes: pa.Table, path: Path) -> None:
    """An episodes table as Parquet: dictionaries only for the columns of few values and
    statistics only for the flat ones (the nested goal and final_obs cost most to encode)."""
    flat = [f.name for f in episodes.schema if not pa.types.is_nested(f.type)]
    pq.write_table(episodes, path, compression="zstd", use_dictionary=["segment", "source"],
                   write_statistics=flat)


def _same_card(target: Path, card: TaskCard) -> bool:
    """Whether the store already keeps ``card`` at ``target`` (a damaged or linked file there is
    not the card: it is replaced)."""
    if target.is_symlink() or not target.is_file():
        return False
    try:
        return read_card(target, card.name, follow_links=False).raw == card.raw
    except InvalidData:
        return False


@dataclass(frozen=True)
class BrokenVersion:
    """A named version that cannot be read; ``problem`` says which file and why."""

    id: str
    names: tuple[str, ...]
    problem: str


class StoreCore:
    """One store's folders: its names, versions, segments, policies and commits."""

    def __init__(self, root: Path, remote: Remote | None = None):
        self.root = Path(root)
        self.remote = remote
        """The store on object storage whose cache ``root`` is (None: a local store)."""
        self.location = remote.url if remote is not None else str(self.root)
        """Where the store is, as users name it: its folder, or its URL."""
        self.checks = FileChecks(self.root) if remote is None else RemoteChecks(self.root, remote)
        self.segments = Segments(self.root, self.checks, self.writing, self.segment_users)
        self.version_refs = RefTable(
            self.root / "refs", "version", self._has_version, lock=self.root / "lock",
            where=self.location, not_found=VersionNotFound, ambiguous=AmbiguousVersion,
            remote=remote)
        self.run_refs = RefTable(
            self.root / "refs" / "runs", "run",
            lambda rid: os.path.isfile(self.root / "runs" / f"{rid}.json"),
            lock=self.root / "lock", where=self.location, not_found=RunNotFound,
            ambiguous=Ambiguous, id_rule=is_run_id, remote=remote)

        self.card_problems = use_cards_in(self.root / "cards")
        """The store's own cards that did not load (``cards/<file>`` -> why): skipped,
        named by ``verify``, moved aside by ``gc``."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.location!r})"

    # -- names and lookup -------------------------------------------------------------------

    def _has_version(self, vid: str) -> bool:
        return os.path.isfile(self.root / "versions" / vid / "manifest.json")

    def refs(self) -> dict[str, str]:
        """Every good version name -> version id (damaged refs are left out; ``verify`` names
        them)."""
        return self.version_refs.read()

    def names_of(self, version_id: str) -> list[str]:
        """A version's names, v-names first (one read of ``refs/``)."""
        return self.name_index(policies=False).get(version_id, [])

    def name_index(self, policies: bool = True) -> dict[str, list[str]]:
        """Every named id -> its names in display order (v-names first), versions and (with
        ``policies``) policies, from one read of the ref folders. (Versions and policies name in
        their own folders, so one name may be both.)"""
        scans = [self.version_refs.scan()]
        if policies:
            scans.append(self.policies.refs_table.scan())
        return merged_index(*scans)

    def resolve(self, ref: str | Version) -> str:
        """A name, a full id, an unambiguous id prefix (≥ 4 characters) or a :class:`Version`
        -> the version id."""
        if isinstance(ref, Version):
            return ref.id
        return self.version_refs.resolve(self._as_ref(ref))

    @staticmethod
    def _as_ref(ref: object) -> str:
        if not isinstance(ref, str):
            raise InvalidData(f"a version is named by a string or a Version, not {type(ref)}")
        return ref

    def resolve_run(self, ref: str) -> str:
        """A run id (``run-N``) or a run's tag -> the run id."""
        return self.run_refs.resolve(ref)

    def ref_tables(self) -> tuple[tuple[str, RefTable], ...]:
        """The store's ref tables in lookup order: versions, policies, runs."""
        return (("version", self.version_refs), ("policy", self.policies.refs_table),
                ("run", self.run_refs))

    def find(self, ref: str | Version) -> tuple[str, str]:
        """What ``ref`` names, as (kind, id): a version first, else a policy, else a run (a name
        may be both a version's and a policy's; the version wins)."""
        if isinstance(ref, Version):
            return "version", ref.id
        scans = []
        for kind, table in self.ref_tables():
            scan = table.scan()
            try:
                return kind, table.resolve(ref, scan)
            except NotFound as e:
                if isinstance(e, Ambiguous):
                    raise
                scans.append(scan)
        listed = "; ".join(f"{kind}: {known(scan)}" for kind, scan
                           in zip(("versions", "policies", "runs"), scans, strict=True))
        raise NotFound(f"no version, policy or run {ref!r} in {self.location}; known {listed}")

    def get(self, ref: str | Version) -> Version:
        scan = self.version_refs.scan()  # read once: for the id and for its names
        vid = ref.id if isinstance(ref, Version) else self.version_refs.resolve(
            self._as_ref(ref), scan)
        return self._load(vid, scan.index().get(vid, []))

    def _load(self, vid: str, names: list[str]) -> Version:
        path = self.root / "versions" / vid / "manifest.json"
        why = self.checks.outside(path)
        if why is None:
            try:
                return Version(self, vid, read_manifest(path, vid), tuple(names))
            except FileNotFoundError:
                why = "missing"
            except OSError as e:
                why = f"unreadable ({e.strerror})"
            except ManifestDamaged as e:
                why = str(e)
        raise corrupted(f"versions/{vid[:12]}…/manifest.json", why, names or [vid[:12]])

    def scan_versions(self) -> tuple[list[Version], list[BrokenVersion]]:
        """Every named version, oldest first, and apart those that cannot be read (a damaged
        manifest, a missing file): one broken version leaves the others usable."""
        index = self.name_index(policies=False)
        good, broken = [], []
        for vid, names in index.items():
            try:
                v = self._load(vid, names)
                v.check_files_present()
                good.append(v)
            except Corrupted as e:
                broken.append(BrokenVersion(vid, tuple(names), str(e)))
        good.sort(key=lambda v: (v.manifest.get("created", ""), v.id))
        return good, broken

    def list_versions(self) -> list[Version]:
        """Committed, readable versions, oldest first (:meth:`scan_versions` names the rest)."""
        return self.scan_versions()[0]

    def task_card(self, version: str | Version) -> TaskCard | None:
        v = version if isinstance(version, Version) else self.get(version)
        return v.card

    def segment_users(self, segment: str) -> list[str]:
        """Labels (first name, else short id) of the versions whose manifest names ``segment``,
        read from the raw manifests, damaged or not: for messages about a damaged segment."""
        index = self.name_index(policies=False)
        users = []
        for vid, names in index.items():
            try:
                path = self.root / "versions" / vid / "manifest.json"
                manifest = fsutil.parse_json(path.read_bytes())
                if segment in manifest.get("segments", ()):
                    users.append(names[0])
            except (OSError, ValueError, AttributeError, TypeError):
                continue
        return users

    def refuse_inside(self, path: str | os.PathLike, what: str = "output") -> Path:
        """``path`` as given, unless it resolves inside this store or any other (where it could
        overwrite a segment or a manifest): then one clear error
        (:func:`irpo_data.base.outputs.refuse_in_store`; the store's ``reports/`` takes pages)."""
        from irpo_data.base.outputs import refuse_in_store

        return refuse_in_store(path, what, self.root)

    # -- task cards kept in the store ---------------------------------------------------------

    def add_card(self, path: str | os.PathLike) -> TaskCard:
        """Keep the task card at ``path`` in the store (``cards/<name>.toml``), checked like a
        built-in card, so that every command on this store knows its task; a card of that name
        with other content (built-in, or kept before) is refused."""
        data = read_card_bytes(path)  # read once: what is checked is what is kept
        card = card_of_bytes(data, path)
        self._keep_card(card, data)
        return card

    def keep_card(self, card: TaskCard) -> TaskCard:
        """Keep a card made here (:func:`irpo_data.task.card.derived_card`) in the store."""
        self._keep_card(card, card_text(card).encode())
        return load_task(card.name)

    def _keep_card(self, card: TaskCard, text: bytes) -> None:
        card = add_card(card, f"store {self.location}")  # refuses a clash before writing
        folder = self.root / "cards"
        target = folder / f"{card.name}.toml"
        if folder.is_symlink():
            raise InvalidData(f"{folder} is a symlink; the store never writes through one")
        with fsutil.file_lock(self.root / "lock"):
            if _same_card(target, card):
                return
            folder.mkdir(exist_ok=True)
            fsutil.write_atomic(target, text)
            if self.remote is not None:
                self.remote.keep(f"cards/{card.name}.toml", target, what=f"card {card.name!r}")

    # -- writing ----------------------------------------------------------------------------

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Held (shared) by every writer for its whole write, so gc never removes its files."""
        with fsutil.file_lock(self.root / "gc.lock", shared=True):
            yield

    def check_writable(self) -> None:
        """Refuse, in one line and before any work, a store this process cannot write (a
        read-only mount, folders without write permission): a probe file is made and removed in
        each folder that a commit writes; on object storage, the server's refusal of a second
        create-only put too (:meth:`irpo_data.core.remote.Remote.check_safe`)."""
        if self.remote is not None:
            self.remote.check_safe()
        for sub in ("segments", "versions", "refs", "policies"):
            folder = self.root / sub
            probe = fsutil.tmp_path(folder)
            try:
                os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
                os.unlink(probe)
            except OSError as e:
                raise InvalidData(f"cannot write to the store {self.root} ({sub}/: "
                                  f"{e.strerror or e}); commands that commit need a writable "
                                  "store") from None

    def check_new_name(self, name: str | None) -> None:
        """Refuse ``name`` for a new version before any work is done (:mod:`refs` rules)."""
        if name is not None:
            self.version_refs.check_new(name)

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
        from irpo_data.core.ingest import prepare

        self.check_new_name(name)
        card = load_task(task) if task else None
        prepared = prepare(episodes, card, source or op, allow_nan=allow_nan)
        with self.writing():
            segment = self.segments.write(prepared.steps)
            n = prepared.episodes.num_rows
            table = prepared.episodes.set_column(
                1, "segment", pa.array([segment] * n, pa.string())
            )
            return self.commit(table, spec=prepared.spec, task=task, op=op, params=params,
                               parents=parents, name=name)

    def write_segment(self, steps: pa.Table) -> str:
        """Write steps as a content-addressed Parquet file; returns its sha256."""
        return self.segments.write(steps)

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
        """Commit an episodes table over existing segments as a version named ``name``.

        Content that is already in the store gives back the version that holds it
        (``Version.reused``), named ``name`` too if given, else left with the names it has."""
        self.check_new_name(name)
        if episodes.num_rows == 0:
            raise InvalidData("refusing to commit a version with no episodes")
        segments = pc.unique(episodes.column("segment")).to_pylist()
        if not all(is_id(s) for s in segments):
            raise InvalidData("an episodes table names a segment that is not a checksum")
        with self.writing():
            for s in segments:  # a version is only committed over segments that are whole
                self.segments.verified(s)
            return self._commit(episodes, sorted(segments), spec, task, op, params, parents,
                                name, extra)

    def _commit(self, episodes, segments, spec, task, op, params, parents, name, extra
                ) -> Version:
        tmp = fsutil.tmp_path(self.root / "versions")
        tmp.mkdir()
        try:
            write_episodes(episodes, tmp / "episodes.parquet")
            lengths = episodes.column("length")
            core = {
                "format": FORMAT,
                "task": task,
                "op": {"kind": op, "params": params or {}},
                "parents": list(parents),
                "schema": spec,
                "grid": grid_meta(task),
                "episodes": episodes.num_rows,
                "steps": int(pc.sum(lengths).as_py() or 0),
                "segments": segments,
                "files": {"episodes.parquet": fsutil.sha256_file(tmp / "episodes.parquet")},
                **(extra or {}),
            }
            manifest = build(core)
            vid = manifest["id"]
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
            if self.remote is not None:  # whole on the store before it is named, manifest last
                self.remote.publish_version(tmp, vid, segments, core["files"])
            with fsutil.file_lock(self.root / "lock"):
                reused = self._publish(tmp, vid, core)
                scan = self.version_refs.scan()
                if name is not None or vid not in scan.index():
                    self._name_kept(name, vid, scan)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        v = self.get(vid)
        return Version(self, v.id, v.manifest, v.known_names, reused=reused)

    def _publish(self, tmp: Path, vid: str, core: dict[str, Any]) -> bool:
        """Move the version folder ``tmp`` into place; True when an intact folder of this id was
        already there (the same content, committed before), which is kept as it is."""
        final = self.root / "versions" / vid
        if final.is_dir() and not final.is_symlink():
            try:
                read_manifest(final / "manifest.json", vid)
                episodes_ok = self.checks.problem(
                    final / "episodes.parquet", core["files"]["episodes.parquet"]) is None
            except (OSError, ManifestDamaged):
                episodes_ok = False
            if episodes_ok:
                shutil.rmtree(tmp)
                return True
        if final.is_symlink():  # not the store's: the real folder takes its place
            final.unlink()
        elif final.exists():  # a damaged or half-written folder of this id: never reused
            doomed = fsutil.tmp_path(final.parent)
            os.replace(final, doomed)
            shutil.rmtree(doomed, ignore_errors=True)
        fsutil.publish(tmp, final)
        return False

    def _name_kept(self, name: str | None, vid: str, scan: RefScan) -> None:
        """:meth:`_name`; a name taken since the check before the work (a second writer) leaves
        the version kept, under the next v-name where it has no name yet (an unnamed version
        is what gc removes), and the error says how to name it."""
        try:
            self._name(name, vid, scan)
        except NameExists as e:
            kept = (scan.index().get(vid) or [None])[0]
            if kept is None:
                with contextlib.suppress(NameExists):
                    kept = self._name(None, vid, scan)
            shown = f"{kept} ({vid})" if kept else vid
            raise NameExists(f"{e}; the episodes are kept as version {shown}: name them with "
                             f"`irpo-data tag {kept or vid} NAME`") from None

    def _name(self, name: str | None, vid: str, scan: RefScan) -> str:
        """Under the naming lock (held by the caller, who read ``scan`` under it): ``name``,
        else the next v-name (:meth:`RefTable.name_locked`); returns the name given."""
        return self.version_refs.name_locked(name, vid, scan)

    def _published(self, kind: str, target: str) -> None:
        """On object storage, the objects of the version or policy ``target`` whole there (and
        young enough for gc's grace) before a name is given to it."""
        if self.remote is None:
            return
        if kind == "version":
            manifest = self.get(target).manifest
            self.remote.publish_version(self.root / "versions" / target, target,
                                        manifest["segments"], manifest["files"])
        elif kind == "policy" and (self.root / "policies" / target / "card.json").is_file():
            self.remote.publish_policy(self.root / "policies" / target, target)

    def tag(self, ref: str | Version, name: str) -> Version:
        """Give version ``ref`` another name. Names are never moved."""
        vid = self.resolve(ref)
        self._published("version", vid)
        self.version_refs.create(name, vid)
        return self.get(vid)

    def tag_any(self, ref: str, name: str) -> tuple[str, str]:
        """Name whatever ``ref`` names (:meth:`find`): a version, a policy or a run; returns
        (kind, id)."""
        kind, target = self.find(ref)
        self._published(kind, target)
        dict(self.ref_tables())[kind].create(name, target)
        return kind, target

    def untag(self, name: str) -> tuple[str, str]:
        """Remove the tag ``name`` (a version's, else a policy's, else a run's): never a v-name,
        never a version's or policy's last name. Returns (kind, the id it named)."""
        for kind, table in self.ref_tables():
            scan = table.scan()
            if name in scan.names or name in scan.damaged:
                return kind, table.remove(name, last_name_matters=kind != "run")
        raise NotFound(f"no tag {name!r} in {self.location}")

    # -- the segments' Arrow copies -------------------------------------------------------------

    def segment_path(self, segment: str) -> Path:
        return self.segments.path(segment)

    def cache_path(self, segment: str) -> Path:
        return self.segments.cache_path(segment)

    def segment_table(self, segment: str) -> pa.Table:
        """A segment's steps, verified, memory-mapped from its Arrow copy."""
        return self.segments.table(segment)

    @property
    def policies(self) -> PolicyRegistry:
        """The store's policies (:class:`irpo_data.core.policies.PolicyRegistry`)."""
        return PolicyRegistry(self.root, self.checks, self.remote)
