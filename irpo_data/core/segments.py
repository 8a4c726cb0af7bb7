"""Segment files and verified reads: no read returns bytes whose checksum is not the pinned one.

::

    segments/<sha256>.parquet          immutable steps, named by their checksum
    cache/<sha256>.arrow               uncompressed Arrow IPC copy of that segment, memory-mapped
    cache/<sha256>.arrow.json          {"segment": <sha256 it was made from>, "sha256": <its own>}
    cache/checked/<path>.json          the stamp of a file's last check (below)

A file is hashed again whenever its stamp (size, mtime_ns, ctime_ns, inode, device) differs from the
one recorded when it last matched its checksum, so a warm load costs a ``stat`` per file, not a
hash. A stamp taken within :func:`_margin_ns` of the file's own change time is not trusted (a write
in the same clock tick would leave the stamp unchanged: git's "racily clean" case), and a symlink or
a path that resolves outside the store is refused outright. A damaged file raises
:class:`~irpo_data.base.errors.Corrupted` naming the file and the versions that use it.

An Arrow copy is derived data, and nothing pins its bytes but the segment it was made from: its
sidecar's checksum is only what some writer claimed. So a copy is read only as this store's own
check left it: its stamp is recorded when it is made from the verified Parquet file (or when
``verify`` compares it with that file), and a copy whose stamp is not that one (replaced since,
even with a sidecar that vouches for it; or a store copied here) is made again from the verified
segment, never served. :meth:`Segments.cache_problem` (``verify``) compares a copy's content with
its segment's, whatever its sidecar and stamps say, and drops the stamp of one that differs.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
from collections.abc import Callable
from pathlib import Path

from irpo_data.base import fsutil
from irpo_data.base.errors import Corrupted
from irpo_data.base.lazy import LazyModule
from irpo_data.core.manifest import is_id

pa = LazyModule("pyarrow")
ipc = LazyModule("pyarrow.ipc")
pq = LazyModule("pyarrow.parquet")

Stamp = tuple[int, int, int, int, int]
# The last good stamp of each file this process checked: (stamp, sha256, checked_ns).
_MEMO: dict[str, tuple[Stamp, str, int]] = {}


def forget_checks() -> None:
    """Forget the checks this process remembers: the next read behaves as in a new process
    (stamps on disk still count)."""
    _MEMO.clear()


def _stamp(st: os.stat_result) -> Stamp:
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev)


def _margin_ns(stamp: Stamp) -> int:
    """How long after a file's last change a check must come to be trusted: 0.1 s on file
    systems with fine timestamps, 2 s where they are whole seconds."""
    coarse = stamp[1] % 1_000_000_000 == 0 and stamp[2] % 1_000_000_000 == 0
    return 2_000_000_000 if coarse else 100_000_000


class FileChecks:
    """Checks files of the store at ``root`` against their sha256, remembering good stamps."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._real_root = os.path.realpath(self.root)
        self.stamps = self.root / "cache" / "checked"

    def rel(self, path: Path) -> str:
        try:
            return str(Path(path).relative_to(self.root))
        except ValueError:
            return str(path)

    def problem(self, path: Path, sha: str, full: bool = False, known_only: bool = False,
                vouched_only: bool = False) -> str | None:
        """Why ``path`` is not the file of checksum ``sha`` (None when it is). ``full`` hashes
        it whatever its stamp says (``verify``); ``known_only`` hashes only a file whose stamp
        changed since its last good check, and takes a never-checked file as it is (``list``);
        ``vouched_only`` takes only the very file whose stamp this store recorded with ``sha``
        (a derived file, whose ``sha`` proves nothing by itself), hashing it where that stamp
        is too recent to trust."""
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return "missing"
        except OSError as e:
            return f"unreadable ({e.strerror})"
        if stat.S_ISLNK(st.st_mode):
            return "a symlink; the store holds plain files only"
        if not stat.S_ISREG(st.st_mode):
            return "not a plain file"
        stamp = _stamp(st)
        if not full and self._trusted(path, stamp, sha):
            return None
        if vouched_only and not self._recorded(path, stamp, sha):
            return "not the file this store made (changed since)"
        why = self.outside(path)
        if why is not None or (known_only and not self._known(path, sha)):
            return why
        try:
            actual = fsutil.sha256_file(Path(path))
        except OSError as e:
            return f"unreadable ({e.strerror})"
        if actual != sha:
            return "checksum mismatch"
        self._remember(path, stamp, sha)
        return None

    def outside(self, path: Path) -> str | None:
        """Why ``path`` may not be read as part of the store (a symlink, or a path that resolves
        outside it); None when it may."""
        if os.path.islink(path):
            return "a symlink; the store holds plain files only"
        real = os.path.realpath(path)
        if not real.startswith(self._real_root + os.sep):
            return f"resolves outside the store ({real})"
        return None

    def require(self, path: Path, sha: str, users: Callable[[], list[str]]) -> None:
        """Raise :class:`Corrupted` unless ``path`` holds the bytes of checksum ``sha``."""
        why = self.problem(path, sha)
        if why is not None:
            raise corrupted(self.rel(path), why, users())

    def remember(self, path: Path, sha: str) -> None:
        """Record that ``path``, as it is now, is the file of checksum ``sha`` (the caller made
        it, or compared it, from verified data)."""
        self._remember(path, _stamp(os.lstat(path)), sha)

    def forget(self, path: Path) -> None:
        """Drop the stamp of ``path``: the next read checks it as never seen."""
        _MEMO.pop(str(path), None)
        with contextlib.suppress(OSError):
            os.unlink(self._stamp_path(path))

    def _recorded(self, path: Path, stamp: Stamp, sha: str) -> bool:
        """Whether the stamp recorded for ``path`` is ``stamp`` with ``sha`` (another process may
        have recorded a newer one than this process remembers)."""
        known = _MEMO.get(str(path))
        if known is None or known[0] != stamp:
            known = self._load_stamp(path)
        return known is not None and known[0] == stamp and known[1] == sha

    def _known(self, path: Path, sha: str) -> bool:
        known = _MEMO.get(str(path)) or self._load_stamp(path)
        return known is not None and known[1] == sha

    def _trusted(self, path: Path, stamp: Stamp, sha: str) -> bool:
        key = str(path)
        known = _MEMO.get(key) or self._load_stamp(path)
        if known is None or known[0] != stamp or known[1] != sha:
            return False
        changed = max(stamp[1], stamp[2])
        return changed < known[2] - _margin_ns(stamp)

    def _stamp_path(self, path: Path) -> Path:
        return self.stamps / (self.rel(path).replace(os.sep, "~") + ".json")

    def _load_stamp(self, path: Path) -> tuple[Stamp, str, int] | None:
        try:
            raw = fsutil.parse_json(self._stamp_path(path).read_bytes())
            known = (tuple(int(x) for x in raw["stamp"]), str(raw["sha256"]), int(raw["checked"]))
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if len(known[0]) != 5:
            return None
        _MEMO[str(path)] = known
        return known

    def _remember(self, path: Path, stamp: Stamp, sha: str) -> None:
        checked = _wall_ns()
        _MEMO[str(path)] = (stamp, sha, checked)
        record = json.dumps({"stamp": list(stamp), "sha256": sha, "checked": checked}).encode()
        with contextlib.suppress(OSError):  # a read-only store checks again next time
            self.stamps.mkdir(parents=True, exist_ok=True)
            tmp = fsutil.tmp_path(self.stamps)
            tmp.write_bytes(record)  # a stamp is a hint: no fsync, a torn one is just a miss
            os.replace(tmp, self._stamp_path(path))


def _wall_ns() -> int:
    import time

    return time.time_ns()


def corrupted(rel: str, why: str, users: list[str]) -> Corrupted:
    used = f"; used by {', '.join(users)}" if users else ""
    return Corrupted(f"{rel} is damaged ({why}){used}; nothing was read. Restore the file, or "
                     "run `irpo-data verify` to list all damage")


class Segments:
    """The store's segment files: write one, read one back verified (through its Arrow copy).

    ``hold()`` is the writers' shared lock (gc waits for it); ``users(sha)`` labels the versions
    that use a segment, for the error that names a damaged one.
    """

    def __init__(self, root: Path, checks: FileChecks,
                 hold: Callable[[], contextlib.AbstractContextManager],
                 users: Callable[[str], list[str]]):
        self.root, self.checks, self.hold, self.users = Path(root), checks, hold, users

    def path(self, sha: str) -> Path:
        if not is_id(sha):
            raise Corrupted(f"{sha!r} is not a segment checksum; an episodes table is damaged")
        return self.root / "segments" / f"{sha}.parquet"

    def cache_path(self, sha: str) -> Path:
        return self.root / "cache" / f"{sha}.arrow"

    def write(self, steps: pa.Table) -> str:
        """Write steps as a content-addressed Parquet file; returns its sha256."""
        folder = self.root / "segments"
        tmp = fsutil.tmp_path(folder, ".parquet")
        pq.write_table(steps, tmp, compression="zstd", compression_level=1,
                       use_dictionary=["episode_uid"])
        sha = fsutil.sha256_file(tmp)
        final = folder / f"{sha}.parquet"
        if self.checks.problem(final, sha) is None:
            tmp.unlink()
        else:  # new, or a damaged file of these bytes: this write restores it
            fsutil.publish(tmp, final)
        return sha

    def verified(self, sha: str) -> Path:
        """The segment's Parquet file, checked against its name."""
        path = self.path(sha)
        self.checks.require(path, sha, lambda: self.users(sha))
        return path

    def table(self, sha: str) -> pa.Table:
        """A segment's steps, memory-mapped from its Arrow copy; the copy is checked against the
        checksum recorded when it was made from the verified Parquet file, and made again when
        missing or damaged. A read-only store reads the Parquet itself."""
        source = self.verified(sha)
        try:
            with self.hold():  # gc neither drops the copy being made nor the one being mapped
                path = self._good_cache(sha) or self._write_cache(sha, pq.read_table(source))
                return ipc.open_file(pa.memory_map(str(path))).read_all()
        except OSError:
            return pq.read_table(source)

    def _good_cache(self, sha: str) -> Path | None:
        """The Arrow copy of segment ``sha`` where it is the one this store made (or verify
        compared) from the verified segment; None where it must be made again."""
        path = self.cache_path(sha)
        own = self._sidecar(sha)
        if own is None:
            return None
        return path if self.checks.problem(path, own, vouched_only=True) is None else None

    def _sidecar(self, sha: str) -> str | None:
        """The checksum the copy's sidecar records, where it names segment ``sha``."""
        path = self.cache_path(sha)
        try:
            side = fsutil.parse_json(path.with_name(path.name + ".json").read_bytes())
        except (OSError, ValueError, UnicodeDecodeError):
            return None
        if not isinstance(side, dict) or side.get("segment") != sha or not is_id(
                side.get("sha256")):
            return None
        return side["sha256"]

    def cache_problem(self, sha: str) -> str | None:
        """Why the Arrow copy of segment ``sha`` does not hold that segment's steps (None when
        it does, or there is no copy, or the segment itself is damaged: that is its own
        problem). The copy's content is compared with the verified Parquet file's, whatever its
        sidecar and stamps say; a copy that differs loses its stamp, so the next read makes it
        again, and one that holds the same steps gets a stamp."""
        path = self.cache_path(sha)
        if not os.path.lexists(path):
            return None
        why = self.checks.outside(path)
        if why is not None or not os.path.isfile(path):
            return why or "not a plain file"
        own = self._sidecar(sha)
        if own is None:
            self.checks.forget(path)
            return "its sidecar is missing, unreadable or names another segment"
        try:
            source = self.verified(sha)
        except Corrupted:
            return None
        try:
            same = _steps_digest(ipc.open_file(pa.memory_map(str(path))).read_all()) == \
                _steps_digest(pq.read_table(source))
            matches = fsutil.sha256_file(path) == own
        except (OSError, pa.ArrowException) as e:
            same, matches, why = False, False, f" (unreadable: {str(e).splitlines()[0][:120]})"
        if not same:
            self.checks.forget(path)
            return "does not hold its segment's steps" + (why or "")
        if not matches:
            self.checks.forget(path)
            return "checksum mismatch (not the one its sidecar records)"
        self.checks.remember(path, own)
        return None

    def _write_cache(self, sha: str, steps: pa.Table) -> Path:
        folder = self.root / "cache"
        folder.mkdir(exist_ok=True)
        tmp = fsutil.tmp_path(folder, ".arrow")
        with pa.OSFile(str(tmp), "wb") as sink, ipc.new_file(sink, steps.schema) as writer:
            writer.write_table(steps.combine_chunks())
        own = fsutil.sha256_file(tmp)
        final = self.cache_path(sha)
        with contextlib.suppress(FileNotFoundError):  # a damaged copy is replaced, not kept
            os.unlink(final.with_name(final.name + ".json"))
        fsutil.publish(tmp, final)
        record = json.dumps({"segment": sha, "sha256": own}).encode()
        fsutil.write_atomic(final.with_name(final.name + ".json"), record)
        self.checks.remember(final, own)  # made here from the verified segment: vouched for
        return final


class _Digest:
    """A write-only file that keeps the sha256 of what is written to it."""

    def __init__(self) -> None:
        import hashlib

        self.hash, self.closed = hashlib.sha256(), False

    def write(self, data) -> int:
        self.hash.update(data)
        return len(data)

    def flush(self) -> None:
        return None

    def writable(self) -> bool:
        return True

    def close(self) -> None:
        self.closed = True


def _steps_digest(steps: pa.Table) -> str:
    """The sha256 of ``steps`` as one Arrow IPC file, as :meth:`Segments._write_cache` writes a
    copy: equal for equal schemas and buffers (NaN included), streamed, never held whole."""
    sink = _Digest()
    with ipc.new_file(pa.PythonFile(sink, mode="w"), steps.schema) as writer:
        writer.write_table(steps.combine_chunks())
    return sink.hash.hexdigest()

