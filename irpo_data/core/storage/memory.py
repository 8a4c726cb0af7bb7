"""The in-memory backend: objects in a dict, every call serialised by one lock.

``memory://name/prefix`` opens the bucket ``name`` of this process (made on first use), so
several stores opened on one URL share their objects, as processes share a bucket: the races
between writers are then exact and repeatable in a test. The etag is the MD5 of the bytes, as
S3's is for a single-part object.
"""

from __future__ import annotations

import hashlib
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from irpo_data.core.storage import base


@dataclass
class Bucket:
    """One bucket's objects: key -> (bytes, etag, mtime), behind one lock."""

    objects: dict[str, tuple[bytes, str, float]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)


class MemoryStorage(base.Storage):
    """Keys under ``prefix`` in the process-wide bucket ``name``."""

    BUCKETS: ClassVar[dict[str, Bucket]] = {}
    _made = threading.Lock()

    def __init__(self, name: str = "default", prefix: str = ""):
        with self._made:
            self.bucket = self.BUCKETS.setdefault(name, Bucket())
        self.name, self.prefix = name, prefix.strip("/")
        self.url = f"memory://{name}" + (f"/{self.prefix}" if self.prefix else "")

    @classmethod
    def from_url(cls, url: str) -> MemoryStorage:
        name, _, prefix = url.removeprefix("memory://").partition("/")
        return cls(name or "default", prefix)

    @classmethod
    def forget(cls, name: str) -> None:
        """Drop the bucket ``name`` and its objects (tests start from nothing)."""
        with cls._made:
            cls.BUCKETS.pop(name, None)

    def _full(self, key: str) -> str:
        base.check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def get(self, key: str) -> bytes:
        with self.bucket.lock:
            return self._entry(key)[0]

    def get_to(self, key: str, path: Path) -> base.ObjectInfo:
        with self.bucket.lock:
            data, etag, mtime = self._entry(key)
        Path(path).write_bytes(data)
        return base.ObjectInfo(key, len(data), etag, mtime)

    def head(self, key: str) -> base.ObjectInfo:
        with self.bucket.lock:
            data, etag, mtime = self._entry(key)
        return base.ObjectInfo(key, len(data), etag, mtime)

    def _entry(self, key: str) -> tuple[bytes, str, float]:
        try:
            return self.bucket.objects[self._full(key)]
        except KeyError:
            raise base.NoSuchObject(f"{self.url}/{key} is missing") from None

    def list(self, prefix: str = "") -> list[base.ObjectInfo]:
        root = f"{self.prefix}/" if self.prefix else ""
        with self.bucket.lock:
            items = [(k[len(root):], v) for k, v in self.bucket.objects.items()
                     if k.startswith(root + prefix)]
        return sorted((base.ObjectInfo(k, len(d), e, m) for k, (d, e, m) in items),
                      key=lambda i: i.key)

    def put_new(self, key: str, data: base.Data) -> base.ObjectInfo:
        body = base.read_data(data)
        full = self._full(key)
        with self.bucket.lock:
            if full in self.bucket.objects:
                raise base.AlreadyExists(f"{self.url}/{key} exists")
            return self._store(key, full, body)

    def put_if_match(self, key: str, data: base.Data, etag: str) -> base.ObjectInfo:
        body = base.read_data(data)
        full = self._full(key)
        with self.bucket.lock:
            now = self._entry(key)[1]
            if now != etag:
                raise base.PreconditionFailed(f"{self.url}/{key} changed (etag {now}, not {etag})")
            return self._store(key, full, body)

    def _store(self, key: str, full: str, body: bytes) -> base.ObjectInfo:
        etag = f'"{hashlib.md5(body, usedforsecurity=False).hexdigest()}"'
        mtime = time.time()
        self.bucket.objects[full] = (body, etag, mtime)
        return base.ObjectInfo(key, len(body), etag, mtime)

    def delete(self, key: str) -> None:
        full = self._full(key)
        with self.bucket.lock:
            self.bucket.objects.pop(full, None)
