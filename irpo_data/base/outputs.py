"""Every file a command writes outside the store goes through here: ``--out`` files, plots,
report pages and their figures, exports (Parquet, Minari, policies), a scratch store.

The rules, one for every output:

* **Whole or not at all.** A file is written under a staging name beside it
  (``.irpo-tmp-<pid>-<hex>-<name>``), fsynced and renamed into place; a failed write (a full
  disk, no permission) is one line and leaves nothing behind. What a killed writer leaves is a
  staging name, which the next write into that folder removes (its process is gone).
* **No link is followed.** A symlink at an output path is refused, never written through (and
  a rename replaces a link planted after the check rather than following it); so is a FIFO, a
  device, a socket or a folder where a file goes. A folder that is filled (a page, an export)
  may not be a link either; the folders above it may, where they resolve outside every store.
* **Nothing lands in a store.** A path that resolves into a store (the one being used, or any
  folder holding ``store.json`` at or above the resolved path) is refused; the one exception is
  the store's own ``reports/`` (it holds no data: ``quickstart`` writes its page there), where it
  is a real folder directly in its store, not a link.
* **A user's files are theirs.** A folder the tool fills holds a mark, :data:`MARK`, listing the
  files it wrote there. A non-empty folder without the mark is refused unless the command's
  ``--overwrite`` is given; in any folder only listed files are ever removed, and nothing else
  in it is touched.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, NameExists

STAGE_PREFIX = ".irpo-tmp-"
"""Staging names of outputs: ``<prefix><pid>-<hex>-<name>``."""
MARK = ".irpo-data-output.json"
"""The mark of a folder the tool filled: ``{"irpo-data": kind, "files": [...]}``."""
STORE_FILE = "store.json"
"""What makes a folder a store (:mod:`irpo_data.core.store` writes it)."""
_LEFTOVERS = (STAGE_PREFIX, fsutil.TMP_PREFIX)
"""Prefixes of what a killed writer leaves inside a folder it fills (``.tmp-``: older
releases' exports); beside an output only :data:`STAGE_PREFIX` names are the tool's."""

Writer = Callable[[Path], Any]


# -- where an output may go ---------------------------------------------------------------------


def store_around(path: str | os.PathLike) -> Path | None:
    """The store that ``path`` resolves into: the nearest folder at or above its resolved
    path that holds ``store.json`` (None when there is none)."""
    real = Path(os.path.realpath(path))
    for folder in (real, *real.parents):
        if (folder / STORE_FILE).is_file():
            return folder
    return None


def refuse_in_store(path: str | os.PathLike, what: str = "output",
                    store: str | os.PathLike | None = None) -> Path:
    """``path`` as given, unless it resolves into ``store`` or into any other store: then one
    clear error. A path strictly inside a store's own ``reports/`` is let through, where that
    is a real folder (not a link) directly in its store."""
    target = Path(path)
    real = Path(os.path.realpath(target))
    roots = [Path(os.path.realpath(store))] if store is not None else []
    found = store_around(target)
    if found is not None:
        roots.append(found)
    for root in roots:
        if real != root and root not in real.parents:
            continue
        if _in_reports(real, root):
            continue
        where = store if store is not None and Path(os.path.realpath(store)) == root else root
        raise InvalidData(f"refusing to write the {what} {target} inside the store {where}; "
                          "pick a path outside it")
    return target


def _in_reports(real: Path, root: Path) -> bool:
    """Whether the resolved path ``real`` lies strictly inside ``root``'s ``reports/``, a real
    folder (a link there resolves elsewhere, so ``real`` is not inside it)."""
    reports = root / "reports"
    return reports in real.parents and not os.path.islink(reports)


def _kind(mode: int) -> str:
    return ("a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "a device" if
            stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise InvalidData(f"cannot write {path}: {e.strerror}") from None


def _refuse_link(path: Path) -> None:
    try:
        to = os.readlink(path)
    except OSError:
        to = "?"
    raise InvalidData(f"refusing to write {path}: it is a symlink (to {to}), and an output is "
                      "never written through a link; remove it or pick another path")


def check_file(path: str | os.PathLike, what: str = "output",
               store: str | os.PathLike | None = None) -> Path:
    """``path`` checked as the place of one output file, or one clear error: a symlink there,
    a FIFO, device, socket or folder, a missing parent folder, or a place inside a store."""
    path = Path(path)
    st = _lstat(path)
    if st is not None and stat.S_ISLNK(st.st_mode):
        _refuse_link(path)
    if not path.parent.is_dir():
        raise InvalidData(f"cannot write {path}: the folder {path.parent} does not exist")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InvalidData(f"refusing to write {path}: it is {_kind(st.st_mode)}, and an output "
                          "is written (and replaced) as a regular file only")
    refuse_in_store(path, what, store)
    return path


# -- one file -------------------------------------------------------------------------------------


def staging_path(folder: Path, name: str) -> Path:
    """A fresh staging name in ``folder`` for ``name`` (this process's, so a later run can tell
    that its writer is gone)."""
    return folder / f"{STAGE_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:12]}-{name[-120:]}"


def clear_leftovers(folder: Path, inside: bool = False) -> None:
    """Remove the staging names that killed writers left in ``folder`` (of processes that are
    gone); ``inside`` a folder the tool fills, older releases' ``.tmp-`` names too."""
    for prefix in _LEFTOVERS if inside else (STAGE_PREFIX,):
        fsutil.remove_dead_temporaries(folder, prefix)


def write_file(path: str | os.PathLike, write: Writer, what: str = "output",
               store: str | os.PathLike | None = None) -> Path:
    """``write(tmp)`` under a staging name beside ``path``, then renamed onto it: the one way
    a file is written outside the store. ``path`` is checked first (:func:`check_file`); a
    failed write is one :class:`InvalidData` line, with the staging file removed. ``write``
    may raise :class:`OSError` (a full disk) for that line; its other errors pass through, the
    staging file removed all the same."""
    path = check_file(path, what, store)
    folder = path.parent
    clear_leftovers(folder)
    tmp = staging_path(folder, path.name)
    try:
        write(tmp)
        st = _lstat(tmp)
        if st is None or not stat.S_ISREG(st.st_mode):
            raise InvalidData(f"could not write {path}: its writer made no file")
        fsutil.fsync_file(tmp)  # a full disk may only say so here (delayed allocation)
        os.replace(tmp, path)
    except OSError as e:
        raise InvalidData(f"could not write {path}: {e.strerror or e}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
    return path


def write_text(path: str | os.PathLike, text: str, what: str = "output",
               store: str | os.PathLike | None = None) -> Path:
    """:func:`write_file` of ``text`` (UTF-8)."""
    return write_file(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), what, store)


# -- a folder the tool fills ------------------------------------------------------------------


def read_mark(folder: Path) -> dict[str, Any] | None:
    """The mark of ``folder`` (None when it has none, or one that is not a plain file of the
    right shape: then it is not the tool's folder)."""
    path = folder / MARK
    st = _lstat(path)
    if st is None or not stat.S_ISREG(st.st_mode) or st.st_size > 1 << 20:
        return None
    try:
        mark = fsutil.parse_json(path.read_bytes())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    files = mark.get("files") if isinstance(mark, dict) else None
    if not isinstance(mark, dict) or not isinstance(mark.get("irpo-data"), str) or not (
            isinstance(files, list) and all(isinstance(f, str) and _plain_name(f)
                                            for f in files)):
        return None
    return mark


def _plain_name(name: str) -> bool:
    return (bool(name) and "/" not in name and "\0" not in name and name not in (".", "..", MARK)
            and not name.startswith(_LEFTOVERS))


class OutputFolder:
    """A folder that a command fills with files of its own, marked as its own.

    Every file is first written into a staging folder; :meth:`commit` publishes them all at the
    end, so a command refused or killed midway changes nothing visible. A new or empty folder is
    staged beside it and renamed into place whole. An existing one is filled in place (its
    staging folder inside it) when it is the tool's own folder of the same ``kind`` and
    ``reuse`` allows that (a page drawn again), or with ``overwrite``: the files are renamed
    into it one by one, listed in its mark before; a file the mark does not list is replaced
    only with ``overwrite``, and the listed files this run did not write are removed. As a
    context manager the folder is committed when the block ends, and its staging removed when
    the block raises.
    """

    def __init__(self, path: str | os.PathLike, kind: str, *, overwrite: bool = False,
                 reuse: bool = True, store: str | os.PathLike | None = None):
        self.path, self.kind, self.overwrite = Path(path), kind, overwrite
        self.listed: list[str] = []
        """What the mark lists (in place): the files this folder holds of the tool's."""
        self.written: list[str] = []
        """The names handed out by :meth:`file` (a writer may still have made nothing)."""
        self.stage: Path | None = None
        self.in_place = self._check(reuse, store)

    def _check(self, reuse: bool, store: str | os.PathLike | None) -> bool:
        """Refuse the folder in one line, or say whether it is filled in place."""
        path = self.path
        st = _lstat(path)
        if st is not None and stat.S_ISLNK(st.st_mode):
            _refuse_link(path)
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise InvalidData(f"{path} is not a folder")
        if not path.parent.is_dir():
            raise InvalidData(f"cannot write {path}: the folder {path.parent} does not exist")
        refuse_in_store(path, self.kind, store)
        clear_leftovers(path.parent)
        if st is None:
            return False
        clear_leftovers(path, inside=True)
        mark = read_mark(path)
        own = mark is not None and mark["irpo-data"] == self.kind
        others = sorted(n for n in os.listdir(path) if n != MARK or not own)
        if not others:  # empty, or only its mark: nothing of anyone's to keep
            self.listed = list(mark["files"]) if own else []
            return own
        if own and reuse or self.overwrite:
            self.listed = list(mark["files"]) if own else []
            return True
        if own:
            raise NameExists(f"{path} holds an earlier {self.kind}; pick a new or empty folder, "
                             "or pass --overwrite to replace it")
        shown = ", ".join(others[:3]) + (", …" if len(others) > 3 else "")
        raise NameExists(f"{path} is not an empty folder and irpo-data did not fill it (it holds "
                         f"{shown}); pick a new or empty one, or pass --overwrite to write its "
                         "files beside them")

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is None:
            self.commit()
        else:
            self.abandon()

    def check(self, names: list[str] | tuple[str, ...]) -> None:
        """Refuse now, before any work, a link or anything but a regular file at any of
        ``names`` in an existing folder (:meth:`file` checks each again)."""
        if self.in_place:
            for name in names:
                check_file(self.path / name, self.kind)

    def file(self, name: str) -> Path:
        """Where this folder's file ``name`` is written now (hand it to :func:`write_file`): in
        the staging folder, under its own name. In an existing folder the place it will take is
        checked first: no link, a regular file or nothing, and a file the mark does not list
        only with ``overwrite``."""
        if not _plain_name(name):
            raise InvalidData(f"{name!r} is not a file name an output folder takes")
        if name in self.written:
            raise InvalidData(f"{self.path / name} is written twice")
        if self.in_place:
            final = check_file(self.path / name, self.kind)
            if name not in self.listed and final.exists() and not self.overwrite:
                raise NameExists(f"refusing to replace {final}: irpo-data did not write it; "
                                 "move it away or pass --overwrite")
        if self.stage is None:
            where = self.path if self.in_place else self.path.parent
            self.stage = staging_path(where, self.path.name)
            self.stage.mkdir()
        self.written.append(name)
        return self.stage / name

    def write(self, name: str, write: Writer) -> Path:
        """:func:`write_file` of the folder's file ``name``; returns its final path."""
        write_file(self.file(name), write, self.kind)
        return self.path / name

    def made(self) -> list[str]:
        """The files this run wrote: handed out by :meth:`file`, and there."""
        return [n for n in self.written if self.stage is not None
                and _lstat(self.stage / n) is not None]

    def _mark(self, folder: Path, files: list[str]) -> None:
        write_text(folder / MARK, json.dumps({"irpo-data": self.kind, "files": files},
                                             indent=1) + "\n", self.kind)

    def commit(self) -> Path:
        """Publish what was written: a new folder renamed into place whole (onto an empty
        one); in place, each file renamed onto its name (listed in the mark first), then the
        listed files this run did not write removed (regular files only)."""
        made = self.made()
        if not self.in_place:
            if self.stage is None:  # nothing written: an empty folder of the tool's
                self.stage = staging_path(self.path.parent, self.path.name)
                self.stage.mkdir()
            self._mark(self.stage, made)
            fsutil.fsync_dir(self.stage)
            try:
                os.replace(self.stage, self.path)
            except OSError as e:
                self.abandon()
                raise InvalidData(f"could not write {self.path}: {e.strerror or e} (did another "
                                  "command fill it meanwhile?)") from None
            self.stage = None
            fsutil.fsync_dir(self.path.parent)
            return self.path
        self._mark(self.path, [*self.listed, *(n for n in made if n not in self.listed)])
        try:
            for name in made:  # a link planted since the check is replaced, never followed
                os.replace(self.stage / name, self.path / name)
        except OSError as e:
            self.abandon()
            raise InvalidData(f"could not write {self.path}: {e.strerror or e}") from None
        for name in self.listed:
            if name not in made:
                _remove_plain(self.path / name)
        self._mark(self.path, made)
        self.abandon()
        fsutil.fsync_dir(self.path)
        return self.path

    def abandon(self) -> None:
        """Remove the staging folder: nothing of this run becomes visible."""
        if self.stage is not None:
            import shutil

            shutil.rmtree(self.stage, ignore_errors=True)
            self.stage = None


def _remove_plain(path: Path) -> None:
    """Remove ``path`` where it is a regular file (a link or folder put there is left)."""
    st = _lstat(path)
    if st is not None and stat.S_ISREG(st.st_mode):
        with contextlib.suppress(OSError):
            path.unlink()
