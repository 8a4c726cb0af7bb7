"""The local-disk backend: a key is a file under a folder, in the store's own layout.

A create-only put writes a temporary file in the key's folder, fsyncs it and hard-links it
into place (``link`` fails when the name is taken, so two writers never both succeed), then
fsyncs the folder; the bytes are exactly the ones given. A put-if-match compares and replaces
under the folder's ``lock`` flock (the store's naming lock), so it never interleaves with
another. The etag is the file's identity and change stamp: each replacement is a new inode.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
from pathlib import Path

from irpo_data.base import fsutil
from irpo_data.core.storage.base import (
    AlreadyExists,
    Data,
    NoSuchObject,
    ObjectInfo,
    PreconditionFailed,
    Storage,
    check_key,
)

LOCK = "lock"


class LocalStorage(Storage):
    """Keys as files under ``root``; compare-and-swap holds the flock ``root/lock``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.url = f"file://{os.path.abspath(self.root)}"

    @classmethod
    def from_url(cls, url: str) -> LocalStorage:
        return cls(url.removeprefix("file://"))

    def path(self, key: str) -> Path:
        return self.root / check_key(key)

    def get(self, key: str) -> bytes:
        path = self.path(key)
        try:
            self._regular(path)
            return path.read_bytes()
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
            raise NoSuchObject(f"{self.url}/{key} is missing") from None

    def get_to(self, key: str, path: Path) -> ObjectInfo:
        info = self.head(key)
        shutil.copyfile(self.path(key), path)
        return info

    def head(self, key: str) -> ObjectInfo:
        path = self.path(key)
        try:
            return _info(key, self._regular(path))
        except (FileNotFoundError, NotADirectoryError):
            raise NoSuchObject(f"{self.url}/{key} is missing") from None

    @staticmethod
    def _regular(path: Path) -> os.stat_result:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode):  # a folder, a symlink, a FIFO: no object
            raise FileNotFoundError(path)
        return st

    def list(self, prefix: str = "") -> list[ObjectInfo]:
        out = []
        for folder, dirs, files in os.walk(self.root):
            dirs[:] = [d for d in dirs if not d.startswith(fsutil.TMP_PREFIX)]
            for name in files:
                if name.startswith(fsutil.TMP_PREFIX):
                    continue
                path = Path(folder, name)
                key = path.relative_to(self.root).as_posix()
                if key.startswith(prefix):
                    with contextlib.suppress(FileNotFoundError):
                        st = os.lstat(path)
                        if stat.S_ISREG(st.st_mode):
                            out.append(_info(key, st))
        return sorted(out, key=lambda i: i.key)

    def put_new(self, key: str, data: Data) -> ObjectInfo:
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = self._staged(final, data)
        try:
            try:
                os.link(tmp, final)
            except FileExistsError:
                raise AlreadyExists(f"{self.url}/{key} exists") from None
            except OSError as e:  # a file system without hard links: the same test, locked
                if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EXDEV):
                    raise
                with fsutil.file_lock(self.root / LOCK):
                    if os.path.lexists(final):
                        raise AlreadyExists(f"{self.url}/{key} exists") from None
                    os.replace(tmp, final)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        fsutil.fsync_dir(final.parent)
        return self.head(key)

    def put_if_match(self, key: str, data: Data, etag: str) -> ObjectInfo:
        final = self.path(key)
        with fsutil.file_lock(self.root / LOCK):
            now = self.head(key).etag
            if now != etag:
                raise PreconditionFailed(f"{self.url}/{key} changed (etag {now}, not {etag})")
            fsutil.publish(self._staged(final, data), final)
        return self.head(key)

    def delete(self, key: str) -> None:
        path = self.path(key)
        with contextlib.suppress(FileNotFoundError, NotADirectoryError):
            self._regular(path)
            path.unlink()
            fsutil.fsync_dir(path.parent)

    @staticmethod
    def _staged(final: Path, data: Data) -> Path:
        """``data`` in a fsynced temporary file beside ``final``."""
        tmp = fsutil.tmp_path(final.parent)
        try:
            if isinstance(data, Path):
                shutil.copyfile(data, tmp)
            else:
                tmp.write_bytes(data)
            fsutil.fsync_file(tmp)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return tmp


def _info(key: str, st: os.stat_result) -> ObjectInfo:
    etag = f"{st.st_ino:x}-{st.st_mtime_ns:x}-{st.st_size:x}"
    return ObjectInfo(key, st.st_size, etag, st.st_mtime)
