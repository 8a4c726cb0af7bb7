"""Where a store's objects live: one small interface (:mod:`.base`) and its backends."""

from irpo_data.core.storage.base import (
    AlreadyExists,
    NoSuchObject,
    ObjectInfo,
    PreconditionFailed,
    Storage,
    open_storage,
    storage_url,
)

__all__ = ["AlreadyExists", "NoSuchObject", "ObjectInfo", "PreconditionFailed", "Storage",
           "open_storage", "storage_url"]
