"""The store's objects as keys in a storage: one small interface, and the registry of backends.

A key is a relative path of the store's layout (``segments/<sha256>.parquet``, ``refs/v3``);
a backend maps it to a file (:mod:`.local`), a dict entry (:mod:`.memory`) or an object under
a bucket's prefix (:mod:`.s3`). The calls are the few that a commit without locks needs:

=================  ===========================================================================
``get``            the bytes of a key (``get_to``: into a local file)
``head``           its size, etag (a token that changes with every write) and mtime
``list``           the keys under a prefix, with their heads
``put_new``        create-only: :class:`AlreadyExists` when the key is there, nothing written
``put_if_match``   compare-and-swap: :class:`PreconditionFailed` unless the etag is the one given
``delete``         remove a key (a missing one is no error)
=================  ===========================================================================

Backends are named by the scheme of a store's URL (``s3://bucket/prefix``, ``memory://name``,
``file:///path``) and imported only when one is opened (:func:`open_storage`), so a local store
never loads boto3.
"""

from __future__ import annotations

import importlib
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

from irpo_data.base.errors import InvalidData, StorageError


class AlreadyExists(StorageError):
    """A create-only put found its key taken; nothing was written."""


class PreconditionFailed(StorageError):
    """A put-if-match found another etag at its key (another writer came first)."""


class NoSuchObject(StorageError):
    """A key that holds nothing."""


@dataclass(frozen=True)
class ObjectInfo:
    """What ``head`` and ``list`` tell of a key: its size in bytes, its etag (equal etags mean
    the same write; compare-and-swap compares them) and its modification time (Unix seconds)."""

    key: str
    size: int
    etag: str
    mtime: float


@dataclass(frozen=True)
class Upload:
    """A multipart upload begun and never completed nor aborted (its writer died)."""

    key: str
    upload_id: str
    initiated: float


Data = bytes | Path
"""What a put writes: bytes, or the path of a local file whose bytes are streamed."""

_PART = re.compile(r"[^\x00-\x1f\x7f/\\]+")


def check_key(key: str) -> str:
    """``key`` when it is a relative path of plain parts ('/'-separated, none empty, ``.`` or
    ``..``, no control characters or backslashes); else one clear error."""
    parts = key.split("/") if isinstance(key, str) else []
    if not parts or any(not _PART.fullmatch(p) or p in (".", "..") for p in parts):
        raise InvalidData(f"{key!r} is not a storage key (a relative path of plain names)")
    return key


class Storage(ABC):
    """A flat namespace of keys; every backend passes the same conformance tests."""

    url: str
    """Where the objects live, as a URL (``s3://bucket/prefix``); messages name it."""

    @abstractmethod
    def get(self, key: str) -> bytes:
        """The bytes at ``key``; :class:`NoSuchObject` when there are none."""

    @abstractmethod
    def get_to(self, key: str, path: Path) -> ObjectInfo:
        """Write the bytes at ``key`` into the local file ``path`` (created or replaced; the
        caller checks and publishes it) and return the head of what was read."""

    @abstractmethod
    def head(self, key: str) -> ObjectInfo:
        """Size, etag and mtime of ``key``; :class:`NoSuchObject` when there is none."""

    @abstractmethod
    def list(self, prefix: str = "") -> list[ObjectInfo]:
        """Every key that starts with ``prefix`` (a plain string prefix), sorted."""

    @abstractmethod
    def put_new(self, key: str, data: Data) -> ObjectInfo:
        """Create ``key``; :class:`AlreadyExists`, with nothing written, when it is there."""

    @abstractmethod
    def put_if_match(self, key: str, data: Data, etag: str) -> ObjectInfo:
        """Replace ``key`` if its etag is ``etag``; :class:`PreconditionFailed` otherwise (and
        :class:`NoSuchObject` when it is gone)."""

    @abstractmethod
    def delete(self, key: str) -> None:
        """Remove ``key``; removing a missing key is no error."""

    def uploads(self) -> list[Upload]:
        """Multipart uploads begun under this storage and never finished (none by default)."""
        return []

    def abort(self, upload: Upload) -> None:
        """Abort an unfinished multipart upload, freeing its parts (a backend without
        multipart uploads has none to abort)."""
        raise NotImplementedError(f"{self.url} has no multipart uploads")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"


def read_data(data: Data) -> bytes:
    return data.read_bytes() if isinstance(data, Path) else bytes(data)


# -- the registry ----------------------------------------------------------------------------

BACKENDS = {
    "file": "irpo_data.core.storage.local:LocalStorage",
    "memory": "irpo_data.core.storage.memory:MemoryStorage",
    "s3": "irpo_data.core.storage.s3:S3Storage",
}
"""URL scheme -> the class that serves it, as ``module:Class`` (imported when first opened)."""

REMOTE_SCHEMES = ("s3", "memory")
"""The schemes a store may be opened by (``file://`` is the local backend, for tests)."""

_URL = re.compile(r"(?P<scheme>[a-z][a-z0-9]*):/(?P<rest>/?.*)", re.S)


def storage_url(text: object) -> str | None:
    """``text`` as a storage URL when it names one of :data:`REMOTE_SCHEMES`, else None.
    ``s3:/bucket/p`` (an ``s3://`` URL passed through ``pathlib.Path``) reads as
    ``s3://bucket/p``."""
    m = _URL.fullmatch(str(text)) if isinstance(text, str | Path) else None
    if m is None or m.group("scheme") not in REMOTE_SCHEMES:
        return None
    rest = m.group("rest")
    return f"{m.group('scheme')}://{rest[1:] if rest.startswith('/') else rest}"


def open_storage(url: str) -> Storage:
    """The backend that serves ``url``, its module imported now."""
    scheme = url.split("://", 1)[0] if "://" in url else ""
    target = BACKENDS.get(scheme)
    if target is None:
        raise InvalidData(f"{url!r}: no storage serves the scheme {scheme!r}; known: "
                          f"{', '.join(f'{s}://' for s in BACKENDS)}")
    module, cls = target.split(":")
    try:
        backend = getattr(importlib.import_module(module), cls)
    except ImportError as e:
        raise StorageError(f"{url}: the {scheme} storage needs {e.name}; install it with "
                           f"`pip install 'irpo-data[{scheme}]'`") from None
    return backend.from_url(url)
