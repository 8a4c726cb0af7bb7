"""The front door: a store with one short method per operation.

:class:`Store` is the storage core (:class:`irpo_data.core.store.StoreCore`: names, versions,
commits, policies) with the operations built on it, so that ``store.boost(...)``,
``store.sql(...)`` and ``store.stats(...)`` read as the CLI does. Each method imports (when it
is called: a data command never loads what it does not use) and calls one function of the room
that implements it (``ops``, ``views``, ``interop``, ``core``), which takes the core as its
argument; nothing below this module imports it.

Every method that takes a version accepts a name, a full id, an id prefix or a :class:`Version`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irpo_data.core.store import (
    DEFAULT_STORE,
    BrokenVersion,
    StoreCore,
    check_store_folder,
    create_store_folder,
    resolve_store_path,
)
from irpo_data.core.version import Version

if TYPE_CHECKING:
    import pyarrow as pa

    from irpo_data.base.sandbox import Preview, QueryLimits
    from irpo_data.core.integrity import GcResult, VerifyReport

__all__ = ["DEFAULT_STORE", "BrokenVersion", "Store", "init_store", "open_store",
           "resolve_store_path"]


def init_store(path: str | os.PathLike | None = None) -> Store:
    """Create a store (idempotent on an existing store; refuses a non-empty other folder). A
    URL such as ``s3://bucket/prefix`` makes it on object storage (:mod:`irpo_data.core.remote`)."""
    url = _store_url(path)
    if url is not None:
        return _remote_store(url, create=True)
    return Store(create_store_folder(path))


def open_store(path: str | os.PathLike | None = None) -> Store:
    """The store at ``path`` (else ``IRPO_STORE``, else ``./irpo-store``): a folder, or a URL
    of object storage (``s3://bucket/prefix``), read through its local cache."""
    url = _store_url(path)
    if url is not None:
        return _remote_store(url)
    return Store(check_store_folder(path))


def store_named(path: str | os.PathLike | None = None) -> bool:
    """Whether ``path`` (else ``IRPO_STORE``, else ``./irpo-store``) names a store to open: a
    path given, a storage URL, or a folder that holds one."""
    if path is not None or _store_url(None) is not None:
        return True
    return (resolve_store_path() / "store.json").is_file()


def _store_url(path: str | os.PathLike | None) -> str | None:
    """The storage URL ``path`` (else ``IRPO_STORE``) names, or None for a folder."""
    from irpo_data.core.storage.base import storage_url

    return storage_url(path if path is not None else os.environ.get("IRPO_STORE") or "")


def _remote_store(url: str, create: bool = False) -> Store:
    from irpo_data.core.remote import open_remote

    remote = open_remote(url, create=create)
    return Store(remote.root, remote)


class Store(StoreCore):
    """A store and its operations (the core's methods are :class:`StoreCore`'s)."""

    def verify(self) -> VerifyReport:
        from irpo_data.core.integrity import verify

        return verify(self)

    def gc(self, drop_cache: bool = False, grace: float | None = None) -> GcResult:
        """:func:`irpo_data.core.integrity.gc`; ``grace``: on object storage, the age in seconds
        an unreferenced object must reach to be deleted (default seven days)."""
        from irpo_data.core.integrity import gc

        return gc(self, drop_cache=drop_cache, grace=grace)

    def sql(self, query: str, limits: QueryLimits | None = None, warn=None) -> pa.Table:
        """``query`` (one SELECT) over the store's views, within ``limits`` (default 60 s and
        2 GB); ``warn(line)`` hears of each damaged version left out (default: ``warnings``)."""
        from irpo_data.base.sandbox import DEFAULT_LIMITS
        from irpo_data.views.sql import run_sql

        return run_sql(self, query, limits or DEFAULT_LIMITS, warn=warn)

    def sql_preview(self, query: str, rows: int = 50, limits: QueryLimits | None = None,
                    warn=None) -> Preview:
        """As :meth:`sql`, but only the first ``rows`` rows, as Python values, and the number
        of rows in all: what a terminal shows, without loading pyarrow."""
        from irpo_data.base.sandbox import DEFAULT_LIMITS
        from irpo_data.views.sql import preview_sql

        return preview_sql(self, query, rows, limits or DEFAULT_LIMITS, warn=warn)

    def boost(self, base: str | Version, new: str | Version, f: str | None = None,
              key: str | None = None, name: str | None = None) -> Version:
        from irpo_data.ops.boost import boost

        return boost(self, base, new, f=f, key=key, name=name)

    def filter(self, version: str | Version, where: str, *, order_by: str | None = None,
               limit: int | None = None, name: str | None = None,
               limits: QueryLimits | None = None) -> Version:
        """The episodes of ``version`` for which ``where`` holds, as a new version over the same
        segments (:mod:`irpo_data.ops.filter`)."""
        from irpo_data.base.sandbox import DEFAULT_LIMITS
        from irpo_data.ops.filter import filter_version

        return filter_version(self, version, where, order_by=order_by, limit=limit, name=name,
                              limits=limits or DEFAULT_LIMITS)

    def relabel(self, play: str | Version, task: str | None = None, name: str | None = None,
                progress=None):
        """Play data into goal demonstrations (:mod:`irpo_data.ops.relabel`): ``(version or None,
        report)``."""
        from irpo_data.ops.relabel import relabel

        return relabel(self, play, task=task, name=name, progress=progress)

    def record_eval(self, *, policy: str, task: str, goals: str, seed: int,
                    metrics: dict[str, Any], run: str | None = None,
                    step: str | None = None) -> dict[str, Any]:
        """Keep one evaluation of policy ``policy`` (an id) as a record (``evals`` in sql)."""
        from irpo_data.core.records import record_eval

        return record_eval(self, policy=policy, task=task, goals=goals, seed=seed,
                           metrics=metrics, run=run, step=step)

    def evals(self) -> list[dict[str, Any]]:
        from irpo_data.core.records import evals

        return evals(self)

    def run(self, ref: str) -> dict[str, Any]:
        """A run's record (``runs/<id>.json``), by id or tag."""
        from irpo_data.core.records import read_run

        return read_run(self, self.resolve_run(ref))

    def runs(self) -> list[dict[str, Any]]:
        """Every cycle run: id, status, task, iterations, steps done, the resume command."""
        from irpo_data.core.records import runs

        return runs(self)

    def stats(self, version: str | Version) -> dict[str, Any]:
        from irpo_data.ops.stats import stats

        return stats(self.get(version))

    def diff(self, a: str | Version, b: str | Version, f: str | None = None) -> dict[str, Any]:
        from irpo_data.ops.stats import diff

        return diff(self.get(a), self.get(b), f=f)

    def diff_cells(self, a: str | Version, b: str | Version, f: str | None = None) -> pa.Table:
        """:meth:`diff` cell by cell: each cell's change, episodes and mean f on both sides."""
        from irpo_data.ops.stats import diff_cells

        return diff_cells(self.get(a), self.get(b), f=f)

    def log(self, version: str | Version) -> list[dict[str, Any]]:
        """The lineage of a version back to its imports (:mod:`lineage`)."""
        return self.log_of(self.resolve(version))

    def log_of(self, node_id: str) -> list[dict[str, Any]]:
        """The lineage of a version or a policy, by id."""
        from irpo_data.ops.lineage import log

        return log(self, node_id)

    def plot_coverage(self, version: str | Version, out: str | os.PathLike) -> Path:
        from irpo_data.views.plots import plot_coverage

        return plot_coverage(self.get(version), self.refuse_inside(out, "plot"))

    def plot_returns(self, versions: Sequence[str | Version], out: str | os.PathLike) -> Path:
        from irpo_data.views.plots import plot_returns

        return plot_returns([self.get(v) for v in versions], self.refuse_inside(out, "plot"))

    def plot_difficulty(self, versions: Sequence[str | Version], out: str | os.PathLike) -> Path:
        from irpo_data.views.plots import plot_difficulty

        return plot_difficulty([self.get(v) for v in versions], self.refuse_inside(out, "plot"))

    def import_minari(self, dataset: str, task: str | None = None, name: str | None = None,
                      allow_nan: bool = False) -> Version:
        from irpo_data.interop.minari import import_minari

        return import_minari(self, dataset, task=task, name=name, allow_nan=allow_nan)

    def import_d4rl(self, path: str | os.PathLike, task: str | None = None,
                    name: str | None = None, allow_nan: bool = False) -> Version:
        from irpo_data.interop.d4rl import import_d4rl

        return import_d4rl(self, path, task=task, name=name, allow_nan=allow_nan)

    def import_parquet(self, folder: str | os.PathLike, task: str | None = None,
                       name: str | None = None, allow_nan: bool = False) -> Version:
        from irpo_data.interop.parquet import import_parquet

        return import_parquet(self, folder, task=task, name=name, allow_nan=allow_nan)

    def export_minari(self, version: str | Version, dataset_id: str, backend: str = "arrow",
                      path: str | os.PathLike | None = None, overwrite: bool = False,
                      drop_extra: bool = False) -> str:
        from irpo_data.interop.minari import export_minari, minari_root

        self.refuse_inside(path if path is not None else minari_root(), "Minari dataset")
        return export_minari(self.get(version), dataset_id, backend=backend, path=path,
                             overwrite=overwrite, drop_extra=drop_extra)

    def export_parquet(self, version: str | Version, folder: str | os.PathLike,
                       overwrite: bool = False) -> list[Path]:
        from irpo_data.interop.parquet import export_parquet

        return export_parquet(self.get(version), self.refuse_inside(folder, "export"),
                              overwrite=overwrite)
