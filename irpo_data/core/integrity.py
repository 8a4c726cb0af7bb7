"""``verify``: every kind of damage, named; ``gc``: remove only what no version could name.

``verify`` hashes every file a named version or policy pins, checks every ref, manifest and
episodes table, and lists symlinks (the store holds plain files; nothing here follows one). It
never stops at the first problem, and never raises on a damaged store.

``gc`` refuses to run while a ref, a named version's manifest or its episodes table cannot be read,
since it could not know what that version names; otherwise it removes temporary leftovers,
unnamed version folders, segments and Arrow copies no named version uses, and unnamed policy
folders. It never follows, renames or deletes a symlink: it reports them. Records and cards that
their readers call damaged (an eval or run record, a ``cards/*.toml`` that does not load, a FIFO
there) are moved aside into ``damaged/``, where nothing reads them, so that they stop failing
``verify``; a run's names go with its record.
"""

from __future__ import annotations

import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from irpo_data.base import fsutil
from irpo_data.base.errors import IntegrityError
from irpo_data.core.manifest import ManifestDamaged, is_id, read_manifest
from irpo_data.core.remote import DEFAULT_GRACE

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore

FOLDERS = ("segments", "versions", "refs", "refs/policies", "refs/runs", "cache", "cache/checked",
           "policies", "runs", "evals", "cards")


@dataclass
class VerifyReport:
    checked: int = 0
    problems: list[str] = field(default_factory=list)
    leftovers: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass
class GcResult:
    removed: list[str] = field(default_factory=list)
    symlinks: list[str] = field(default_factory=list)
    """Symlinks found where gc would have removed something: left alone."""
    moved: list[str] = field(default_factory=list)
    """Damaged records and cards moved into ``damaged/`` (``from -> to``)."""


@dataclass
class _Live:
    """What the named versions and policies use, and what stops ``gc``."""

    versions: set[str] = field(default_factory=set)
    segments: set[str] = field(default_factory=set)
    policies: set[str] = field(default_factory=set)
    damage: list[str] = field(default_factory=list)


def _live(store: StoreCore, hash_files: bool, report: VerifyReport | None = None) -> _Live:
    """Walk the refs, manifests and episodes tables. With ``hash_files`` (verify) every file is
    hashed and each problem goes to ``report``; without (gc), only what gc must be sure of."""
    live = _Live()
    named = {"version": live.versions, "policy": live.policies, "run": set()}
    for kind, table in store.ref_tables():
        scan = table.scan()
        prefix = _rel(store, table.folder)
        live.damage += [f"{prefix}/{name}: {why}" for name, why in scan.damaged.items()]
        named[kind].update(scan.names.values())
    for vid in sorted(live.versions):
        live.damage += _version(store, vid, live, hash_files, report)
    if report is not None:
        for pid in sorted(live.policies):
            report.checked += 1
            report.problems += _policy(store, pid)
    return live


def _version(store: StoreCore, vid: str, live: _Live, hash_files: bool,
             report: VerifyReport | None) -> list[str]:
    """Problems of version ``vid``'s manifest and episodes table (each stops gc); with
    ``hash_files`` its other files' problems go to ``report`` too."""
    folder = store.root / "versions" / vid
    rel = f"versions/{vid}"
    if report is not None:
        report.checked += 1
    why = store.checks.outside(folder / "manifest.json")
    if why is not None:
        return [f"{rel}/manifest.json: {why}"]
    try:
        manifest = read_manifest(folder / "manifest.json", vid)
    except (OSError, ManifestDamaged) as e:
        return [f"{rel}/manifest.json: {getattr(e, 'strerror', None) or e}"]
    live.segments.update(manifest["segments"])
    episodes = folder / "episodes.parquet"
    why = store.checks.problem(episodes, manifest["files"]["episodes.parquet"], full=hash_files)
    if why is not None:
        return [f"{rel}/episodes.parquet: {why}"]
    try:
        named = set(pc.unique(pq.read_table(episodes, columns=["segment"]).column("segment"))
                    .to_pylist())
    except (OSError, pa.ArrowException, KeyError) as e:
        return [f"{rel}/episodes.parquet: unreadable ({e})"]
    if not named <= set(manifest["segments"]):
        live.segments.update(s for s in named if is_id(s))
        return [f"{rel}/episodes.parquet: names segments its manifest does not"]
    if report is not None:
        for fname, sha in manifest["files"].items():
            if fname != "episodes.parquet":
                _note(report, f"{rel}/{fname}", store.checks.problem(folder / fname, sha, True))
    return []


def _policy(store: StoreCore, pid: str) -> list[str]:
    registry = store.policies
    card, why = registry.card_problem(pid)
    if why is not None:
        return [f"policies/{pid}/card.json: {why}"]
    out = []
    for fname, sha in card["files"].items():
        why = store.checks.problem(registry.root / pid / fname, sha, full=True)
        if why is not None:
            out.append(f"policies/{pid}/{fname}: {why}")
    return out


def _note(report: VerifyReport, rel: str, why: str | None, hint: str = "") -> None:
    if why is not None:
        report.problems.append(f"{rel}: {why}{'; ' + hint if hint else ''}")


def verify(store: StoreCore) -> VerifyReport:
    """Every problem of the store, each on one line naming the file; files that no version
    references are listed as leftovers (``gc`` removes them), symlinks as problems."""
    report = VerifyReport()
    live = _live(store, hash_files=True, report=report)
    report.problems[:0] = live.damage
    for seg in sorted(live.segments):
        report.checked += 1
        _note(report, f"segments/{seg}.parquet",
              store.checks.problem(store.segment_path(seg), seg, full=True))
        _check_cache(store, seg, report)
    report.problems += [f"{rel}: a symlink; the store holds plain files and never follows one"
                        for rel in _symlinks(store)]
    from irpo_data.core.records import damaged_records

    report.problems += [f"{rel}: {why}" for rel, why in damaged_records(store)]
    report.problems += [f"{rel}: skipped, {why}" for rel, why in
                        getattr(store, "card_problems", {}).items()]
    report.leftovers = [_rel(store, p) for p in _unreferenced(store, live, drop_cache=False)]
    if store.remote is not None:  # on object storage: the objects no name reaches, too
        report.leftovers += [f"{store.remote.url}/{i.key}" for i in store.remote.unreferenced(
            live.versions, live.segments, live.policies)]
    return report


def _check_cache(store: StoreCore, seg: str, report: VerifyReport) -> None:
    """The Arrow copy of ``seg`` against the segment's own content (not against its sidecar,
    which any writer could have made to match)."""
    hint = "a derived copy: the next read makes it again (or `irpo-data gc --drop-cache`)"
    _note(report, _rel(store, store.cache_path(seg)), store.segments.cache_problem(seg), hint)


def gc(store: StoreCore, drop_cache: bool = False, grace: float | None = None) -> GcResult:
    """Remove temporary files, unnamed versions and policies, segments no named version uses,
    and Arrow copies and stamps without a live segment (all derived files with ``drop_cache``).
    Refuses, removing nothing, while any ref, manifest or episodes table is unreadable.

    On object storage the same is done in the local cache, and in the store the unreferenced
    objects older than ``grace`` seconds (default :data:`~irpo_data.core.remote.DEFAULT_GRACE`)
    are deleted and the multipart uploads begun before then aborted: a writer on another
    machine holds no lock here, and the grace keeps what it is about to name. (A local store's
    writers hold its lock instead; ``grace`` is not used there.)"""
    if store.remote is not None:
        store.remote.pull()  # the names as they are now, everywhere
    with fsutil.file_lock(store.root / "gc.lock"), fsutil.file_lock(store.root / "lock"):
        live = _live(store, hash_files=False)
        if live.damage:
            more = f" (and {len(live.damage) - 1} more)" if len(live.damage) > 1 else ""
            raise IntegrityError(f"gc removed nothing: {live.damage[0]}{more}; it cannot tell "
                                 "what a damaged version uses. Run `irpo-data verify`, repair or "
                                 "remove the damaged files, then gc")
        result = GcResult(symlinks=_symlinks(store))
        for path in _unreferenced(store, live, drop_cache):
            _remove(path)
            result.removed.append(_rel(store, path))
        result.moved = _set_aside(store)
        if store.remote is not None:
            result.removed += store.remote.collect(
                live.versions, live.segments, live.policies,
                DEFAULT_GRACE if grace is None else grace)
        return result


def _set_aside(store: StoreCore) -> list[str]:
    """Move the damaged records and the store's cards that do not load into ``damaged/``
    (a run's names removed with its record); ``from -> to`` of each."""
    from irpo_data.core.records import damaged_records

    bad = [rel for rel, _ in damaged_records(store)]
    bad += [rel for rel in getattr(store, "card_problems", {}) if rel.startswith("cards/")]
    moved = []
    for rel in bad:
        source = store.root / rel
        if source.is_symlink() or not os.path.lexists(source):
            continue  # a symlink is reported, never moved; a card that a --card clash hid
        target = store.root / "damaged" / f"{rel}.{uuid.uuid4().hex[:8]}"
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(source, target)
        moved.append(f"{rel} -> {_rel(store, target)}")
        if rel.startswith("runs/") and rel.endswith(".json"):
            _drop_run_names(store, Path(rel).stem)
    if moved:
        fsutil.fsync_dir(store.root / "damaged")
    return moved


def _drop_run_names(store: StoreCore, run_id: str) -> None:
    for e in _entries(store.root / "refs" / "runs"):
        if e.is_file(follow_symlinks=False) and not e.name.startswith(fsutil.TMP_PREFIX):
            try:
                held = Path(e.path).read_text().strip()
            except (OSError, UnicodeDecodeError):
                continue
            if held == run_id:
                os.unlink(e.path)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        # renamed first: a gc killed mid-delete leaves a .tmp-* leftover, never a half folder
        # under a version's own id that a later commit of it would reuse
        doomed = fsutil.tmp_path(path.parent)
        os.replace(path, doomed)
        shutil.rmtree(doomed)
    else:
        path.unlink(missing_ok=True)


def _entries(folder: Path) -> list[os.DirEntry]:
    try:
        with os.scandir(folder) as it:
            return sorted(it, key=lambda e: e.name)
    except (FileNotFoundError, NotADirectoryError):
        return []


def _symlinks(store: StoreCore) -> list[str]:
    out = []
    for sub in (".", *FOLDERS):
        folder = store.root / sub
        if folder.is_symlink():
            out.append(sub)
            continue
        out += [_rel(store, Path(e.path)) for e in _entries(folder) if e.is_symlink()]
    for pid_folder in _entries(store.root / "policies"):
        if pid_folder.is_dir(follow_symlinks=False):
            out += [_rel(store, Path(e.path)) for e in _entries(Path(pid_folder.path))
                    if e.is_symlink()]
    return sorted(set(out))


def _unreferenced(store: StoreCore, live: _Live, drop_cache: bool) -> list[Path]:
    """What gc removes: never a symlink, nothing inside a symlinked folder."""
    out: list[Path] = []
    for sub in (".", *FOLDERS):
        folder = store.root / sub
        if folder.is_symlink():
            continue
        for e in _entries(folder):
            if e.is_symlink():
                continue
            if e.name.startswith(fsutil.TMP_PREFIX):
                out.append(Path(e.path))
            elif sub == "versions" and e.name not in live.versions:
                out.append(Path(e.path))
            elif sub == "segments" and not (e.name.endswith(".parquet")
                                            and e.name[:-8] in live.segments):
                out.append(Path(e.path))
            elif sub == "policies" and e.name not in live.policies:
                out.append(Path(e.path))
            elif sub == "cache" and e.is_file(follow_symlinks=False) and (
                    drop_cache or e.name.split(".", 1)[0] not in live.segments):
                out.append(Path(e.path))
            elif sub == "cache/checked" and (drop_cache or not _stamp_is_live(e.name, live)):
                out.append(Path(e.path))
    return out + _unfinished_checkpoints(store)


def _unfinished_checkpoints(store: StoreCore) -> list[Path]:
    """PPO checkpoints whose writer stopped before it renamed them into place: the ``.tmp-PID-…``
    folders in ``checkpoints/`` and ``runs/*.ckpt/`` of processes no longer alive (a checkpoint
    is written without the store's lock, so a live writer's is left alone)."""
    folders = [store.root / "checkpoints", *sorted((store.root / "runs").glob("*.ckpt"))]
    return [Path(e.path) for folder in folders if not folder.is_symlink()
            for e in _entries(folder) if e.name.startswith(fsutil.TMP_PREFIX)
            and e.is_dir(follow_symlinks=False) and not _writer_alive(e.name)]


def _writer_alive(name: str) -> bool:
    """Whether the process named in ``.tmp-PID-…`` is alive (a name without one: assumed so)."""
    pid = name[len(fsutil.TMP_PREFIX):].split("-", 1)[0]
    if not pid.isdigit():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stamp_is_live(name: str, live: _Live) -> bool:
    """A stamp ``segments~<sha>.parquet.json`` (``cache~…``, ``versions~<id>~…``,
    ``policies~<id>~…``) of a file that gc keeps."""
    parts = name.split("~")
    if len(parts) < 2:
        return False
    kind, rest = parts[0], parts[1]
    if kind in ("segments", "cache"):
        return rest.split(".", 1)[0] in live.segments
    if kind == "versions":
        return rest in live.versions
    if kind == "policies":
        return rest in live.policies
    return False


def _rel(store: StoreCore, path: Path) -> str:
    try:
        return str(path.relative_to(store.root))
    except ValueError:
        return str(path)
