"""Atomic writes and the store's locks.

Every file enters the store the same way: written under a temporary name, fsynced, renamed into
place, and the folder fsynced. A crash leaves the old state plus ``.tmp-*`` leftovers that
``gc`` removes.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from irpo_data.base.errors import StoreLocked

TMP_PREFIX = ".tmp-"


def tmp_path(folder: Path, suffix: str = "") -> Path:
    return folder / f"{TMP_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:12]}{suffix}"


def fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def publish(tmp: Path, final: Path) -> None:
    """fsync ``tmp`` (file or folder of files), rename it to ``final``, fsync the parent."""
    if tmp.is_dir():
        for child in tmp.iterdir():
            fsync_file(child)
        fsync_dir(tmp)
    else:
        fsync_file(tmp)
    os.replace(tmp, final)
    fsync_dir(final.parent)


def write_atomic(path: Path, data: bytes) -> None:
    tmp = tmp_path(path.parent)
    tmp.write_bytes(data)
    publish(tmp, path)


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def file_lock(path: Path, *, shared: bool = False, timeout: float | None = None) -> Iterator[None]:
    """An flock on ``path``; :class:`StoreLocked` after ``timeout`` seconds (``IRPO_LOCK_TIMEOUT``,
    default 60) saying which process holds it."""
    if timeout is None:
        timeout = env_seconds("IRPO_LOCK_TIMEOUT", 60.0)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    mode = (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB
    deadline = time.monotonic() + timeout
    try:
        while True:
            try:
                fcntl.flock(fd, mode)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = _holders(fd)
                    raise StoreLocked(
                        f"{path.name} has been held by another writer{holder} for more than "
                        f"{timeout:g} s; wait for it to finish or raise IRPO_LOCK_TIMEOUT"
                    ) from None
                time.sleep(0.02)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the flock


def lock_holders(path: Path) -> str:
    """`` (pid 123)``: the processes that hold an flock on ``path`` now (empty if none)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return ""
    try:
        return _holders(fd)
    finally:
        os.close(fd)


def _holders(fd: int) -> str:
    """`` (pid 123, 456)``: the processes holding an flock on ``fd``'s file now, from Linux's
    ``/proc/locks`` (waiters, marked ``->``, are not holders); empty where it cannot be read."""
    st = os.fstat(fd)
    where = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return ""
    pids = []
    for line in lines:
        fields = line.split()
        if len(fields) >= 6 and fields[1] == "FLOCK" and fields[5] == where:
            if fields[4].isdigit() and int(fields[4]) not in (0, os.getpid()):
                pids.append(fields[4])
    return f" (pid {', '.join(dict.fromkeys(pids))})" if pids else ""


JSON_MAX_BYTES = 64 << 20
"""The largest JSON record the store reads (manifests, cards, runs, evals, checkpoint state)."""
JSON_MAX_DEPTH = 64
"""The deepest nesting of objects and arrays a JSON record may have."""


def parse_json(data: bytes | str, max_bytes: int = JSON_MAX_BYTES,
               max_depth: int = JSON_MAX_DEPTH) -> Any:
    """``json.loads`` of an untrusted record, bounded: a record over ``max_bytes`` or nested
    deeper than ``max_depth`` raises ``ValueError`` (as malformed JSON does), never a
    ``RecursionError`` or an unbounded allocation."""
    if len(data) > max_bytes:
        raise ValueError(f"a JSON record of {len(data):,} bytes (more than {max_bytes:,})")
    try:
        value = json.loads(data)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None
    stack = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth > max_depth:
                raise ValueError(f"JSON nested deeper than {max_depth} levels")
            stack.extend((child, depth + 1) for child in
                         (node.values() if isinstance(node, dict) else node))
    return value


def env_seconds(name: str, default: float) -> float:
    """A number of seconds from the environment variable ``name`` (``default`` when unset);
    anything but a finite number >= 0 is one clear error naming the variable."""
    import math

    from irpo_data.base.errors import InvalidData

    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise InvalidData(f"{name}={raw[:40]!r} is not a number of seconds >= 0")
    return value


class NotRegular(OSError):
    """:func:`read_regular` found a FIFO, a device, a socket or a folder, or a file over its
    bound; ``str(e)`` says which, in words."""


def read_regular(path: Path, max_bytes: int | None = None, follow_links: bool = True) -> bytes:
    """The bytes of ``path``, a regular file (a symlink's target) of at most ``max_bytes``.

    It is opened without blocking and checked with ``fstat`` before a byte is read: a FIFO
    (whose open or read waits for a writer forever), a device, a socket or a folder raises
    :class:`NotRegular`, and so does a file larger than ``max_bytes`` (a sparse file of
    gigabytes costs nothing on disk and everything to read) and, without ``follow_links``, a
    symlink. A missing file raises ``FileNotFoundError`` as ``open`` does."""
    import stat

    flags = os.O_RDONLY | os.O_NONBLOCK | (0 if follow_links else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except OSError:
        if not follow_links and os.path.islink(path):
            raise NotRegular(f"{path} is a symlink, which is never followed here") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegular(f"{path} is {file_kind(st.st_mode)}, not a regular file")
        if max_bytes is not None and st.st_size > max_bytes:
            raise NotRegular(f"{path} holds {st.st_size:,} bytes, more than the {max_bytes:,} "
                             "expected")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read()
    finally:
        os.close(fd)


def file_kind(mode: int) -> str:
    """What a ``st_mode`` names, in words (``a FIFO``, ``a folder``, ``a device``, …)."""
    import stat

    return ("a regular file" if stat.S_ISREG(mode) else "a folder" if stat.S_ISDIR(mode)
            else "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "not a regular file")


def refuse_links(data: Path) -> None:
    """Refuse a dataset (a folder or a file) that is a symlink or holds one, or any entry that is
    not a regular file or folder: a linked file is another dataset's episode or any file of the
    system, read and hashed as this dataset's. One rule for every import (Minari, D4RL,
    Parquet); HDF5 external links are refused for the same reason."""
    from irpo_data.base.errors import InvalidData

    entries = [data, *data.rglob("*")] if data.is_dir() and not data.is_symlink() else [data]
    links = [p for p in entries if p.is_symlink()]
    if links:
        shown = ", ".join(str(p.relative_to(data.parent)) for p in links[:3])
        raise InvalidData(f"{data} holds symlinks ({shown}{', …' if len(links) > 3 else ''}); "
                          "a dataset is read from its own files only: copy the files in")
    odd = [p for p in entries if p.exists() and not (p.is_file() or p.is_dir())]
    if odd:
        raise InvalidData(f"{odd[0]} is not a regular file (a FIFO, socket or device); a dataset "
                          "is read from regular files only")


def remove_dead_temporaries(folder: Path, prefix: str = TMP_PREFIX) -> None:
    """Remove the files and folders named ``<prefix><pid>-…`` (as :func:`tmp_path` names them)
    in ``folder`` whose process is gone (killed mid-write): what is left there is then only
    what was published."""
    import shutil

    for tmp in Path(folder).glob(f"{prefix}*"):
        pid = tmp.name[len(prefix):].split("-", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid() or tmp.is_symlink():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # its writer is still running
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
