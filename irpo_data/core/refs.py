"""One ref table for versions, policies and runs: names, ids, prefixes, rules.

A ref is a plain file ``refs/<name>`` (``refs/policies/<name>``, ``refs/runs/<name>``) whose
content is exactly the 64-hex id of an existing version (policy), or the id ``run-N`` of an
existing run; anything else is a *damaged* ref, which resolves to nothing and stops ``gc``.
Resolution, in order: a full id names itself, always; then a name; then an id prefix of at
least :data:`MIN_PREFIX` hex characters that one named id starts with.

A new name is refused when it could be read as something else: all-hex names of four or more
characters (an id prefix), a case-insensitive duplicate of an existing name, the schema names DuckDB
reserves (each name is a schema in ``sql``), control characters, and ``v<N>`` chosen by hand (the
automatic names are the store's, given in order).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from irpo_data.base import fsutil
from irpo_data.base.errors import (
    Ambiguous,
    Corrupted,
    InvalidData,
    NameExists,
    NotFound,
    RunNotFound,
)
from irpo_data.core.manifest import is_id
from irpo_data.core.remote import RefTaken, Remote

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_.\-]{0,63}")
AUTO_NAME = re.compile(r"v(\d+)")
LOOKS_AUTO = re.compile(r"[vV]\d+")
LOOKS_HEX = re.compile(r"[0-9a-fA-F]{4,}")
RUN_ID = re.compile(r"run-[1-9]\d{0,8}")
MIN_PREFIX = 4
# DuckDB's catalog and schema names (each version name becomes a schema in `sql`), and the folder
# refs/policies/ that holds the policies' names.
SUBFOLDERS = ("policies", "runs")  # refs/policies/, refs/runs/: the other kinds' names
RESERVED = frozenset({"main", "temp", "information_schema", "pg_catalog", "system", "memory",
                      *SUBFOLDERS})
_LISTED = 12  # names listed in a "not found" line


@dataclass(frozen=True)
class RefScan:
    """One read of a ref folder: the good refs and, apart, the damaged ones with the reason."""

    names: dict[str, str] = field(default_factory=dict)
    damaged: dict[str, str] = field(default_factory=dict)

    def index(self) -> dict[str, list[str]]:
        """id -> its names, automatic names first in order, then the others sorted."""
        out: dict[str, list[str]] = {}
        for name, target in self.names.items():
            out.setdefault(target, []).append(name)
        for names in out.values():
            names.sort(key=display_order)
        return out


def merged_index(*scans: RefScan) -> dict[str, list[str]]:
    """id -> its names over several ref tables (versions and policies name in their own
    folders, so one name may be both), in display order."""
    out: dict[str, list[str]] = {}
    for scan in scans:
        for target, names in scan.index().items():
            out.setdefault(target, []).extend(names)
    for names in out.values():
        names.sort(key=display_order)
    return out


def known(scan: RefScan) -> str:
    """The good names of ``scan`` for an error line: in display order, the first few."""
    names = sorted(scan.names, key=display_order)
    more = f" … ({len(names)} in all)" if len(names) > _LISTED else ""
    return ", ".join(names[:_LISTED]) + more if names else "none yet"


def display_order(name: str) -> tuple:
    m = AUTO_NAME.fullmatch(name)
    return (0, int(m.group(1)), "") if m else (1, 0, name)


class RefTable:
    """The names of one kind of object (``version``, ``policy``) in ``folder``.

    ``exists(id)`` says whether the object a ref points at is there; ``lock`` is the store's
    naming lock, held while a name is created or removed; ``where`` names the store in errors.
    """

    def __init__(self, folder: Path, kind: str, exists: Callable[[str], bool], *, lock: Path,
                 where: str, not_found: type[NotFound], ambiguous: type[Ambiguous],
                 id_rule: Callable[[object], bool] = is_id, remote: Remote | None = None):
        self.folder, self.kind, self.exists, self.lock = Path(folder), kind, exists, lock
        self.where, self.not_found, self.ambiguous = where, not_found, ambiguous
        self.id_rule = id_rule  # what a ref of this table may hold: a 64-hex id, or run-N
        self.remote = remote  # a store on object storage: its refs are created there first

    # -- reading --------------------------------------------------------------------------------

    def scan(self) -> RefScan:
        scan = RefScan()
        if not self.folder.is_dir():
            return scan
        with os.scandir(self.folder) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                if entry.name.startswith(fsutil.TMP_PREFIX) or (
                        entry.name in SUBFOLDERS and self.kind == "version"):
                    continue
                why = self._damage(entry)
                if why:
                    scan.damaged[entry.name] = why
                else:
                    scan.names[entry.name] = _read_small(entry.path)
        return scan

    def _damage(self, entry: os.DirEntry) -> str | None:
        if entry.is_symlink():
            return "a symlink; a ref is a plain file"
        if not entry.is_file(follow_symlinks=False):
            return "not a plain file"
        if not NAME.fullmatch(entry.name):
            return "not a valid name"
        try:
            content = _read_small(entry.path)
        except OSError as e:
            return f"unreadable ({e.strerror})"
        if not self.id_rule(content):
            return f"does not hold a {self.kind} id"
        if not self.exists(content):
            return f"names {self.kind} {content[:12]}, which is not in the store"
        return None

    def read(self) -> dict[str, str]:
        """Every good name -> id."""
        return self.scan().names

    def resolve(self, ref: str, scan: RefScan | None = None) -> str:
        """A full id, a name or a unique id prefix -> the id; one clear error otherwise."""
        if self.id_rule(ref) and self.exists(ref):
            return ref
        scan = self.scan() if scan is None else scan
        if ref in scan.names:
            return scan.names[ref]
        if ref in scan.damaged:
            raise Corrupted(f"{self.kind} name {ref!r} is damaged ({scan.damaged[ref]}); "
                            "run `irpo-data verify`")
        if len(ref) >= MIN_PREFIX and re.fullmatch(r"[0-9a-f]+", ref):
            hits = sorted({i for i in scan.names.values() if i.startswith(ref)})
            if len(hits) == 1:
                return hits[0]
            if hits:
                index = scan.index()
                listed = ", ".join(f"{h[:12]} ({', '.join(index[h])})" for h in hits)
                raise self.ambiguous(f"{self.kind} prefix {ref!r} is ambiguous: {listed}")
        raise self.not_found(f"no {self.kind} {_printable(ref)} in {self.where}; known names: "
                             f"{known(scan)}")

    # -- writing --------------------------------------------------------------------------------

    def check_new(self, name: str, scan: RefScan | None = None, auto: bool = False) -> None:
        """Refuse a name that is malformed or could be read as another name or an id."""
        shown = _printable(name)
        if isinstance(name, str) and LOOKS_HEX.fullmatch(name):
            raise InvalidData(f"{shown} reads as an id prefix; pick a name with a letter past f")
        if not isinstance(name, str) or not NAME.fullmatch(name):
            raise InvalidData(f"invalid name {shown}: use a letter, then up to 63 letters, "
                              "digits, '_', '.' or '-'")
        if name.lower() in RESERVED:
            raise InvalidData(f"{shown} is reserved (a DuckDB schema name or a store folder); "
                              "pick another name")
        if LOOKS_AUTO.fullmatch(name) and not auto:
            raise InvalidData(f"{shown}: v-names are given automatically, in order; pick another")
        scan = self.scan() if scan is None else scan
        taken = {n.lower(): n for n in (*scan.names, *scan.damaged)}
        other = taken.get(name.lower())
        if other == name:
            target = scan.names.get(name)
            what = f"names {self.kind} {target[:12]}" if target else "is a damaged ref"
            raise NameExists(f"name {shown} already {what}; pick another")
        if other is not None:
            raise NameExists(f"name {shown} differs only in case from the name {other!r}; "
                             "pick another")

    def create(self, name: str | None, target: str, auto: bool = False) -> str:
        """Name ``target`` ``name`` (the next ``vN`` if None); returns the name. Held under the
        store's naming lock, so two writers never take one name."""
        with fsutil.file_lock(self.lock):
            return self.name_locked(name, target, self.scan(), auto=auto)

    def name_locked(self, name: str | None, target: str, scan: RefScan, auto: bool = False
                    ) -> str:
        """Under the naming lock (held by the caller, who read ``scan`` under it): name
        ``target`` ``name``, else the next ``vN``; returns the name. On object storage the ref
        is created there first, create-only: an automatic name that another writer took
        meanwhile is followed by the next free one, a chosen one is :class:`NameExists`."""
        tried: list[str] = []
        while True:
            chosen = name if name is not None else self.next_auto_name(scan, tried)
            self.check_new(chosen, scan, auto=auto or name is None)
            try:
                self._write(chosen, target)
                return chosen
            except RefTaken:
                if name is not None:
                    raise
                tried.append(chosen)
                scan = self._reread()

    def _write(self, name: str, target: str) -> None:
        if self.remote is not None:
            self.remote.claim(self._key(name), target)
        self.folder.mkdir(parents=True, exist_ok=True)
        fsutil.write_atomic(self.folder / name, target.encode())

    def _key(self, name: str) -> str:
        return f"{self.folder.relative_to(self.remote.root).as_posix()}/{name}"

    def _reread(self) -> RefScan:
        """The refs read again, from object storage first (another writer named something)."""
        if self.remote is not None:
            self.remote.pull([self._key("")], locked=True)
        return self.scan()

    def remove(self, name: str, last_name_matters: bool = True) -> str:
        """Remove the tag ``name``; refuses a v-name and (``last_name_matters``) an object's
        last name, which gc would then delete. Returns the id it named."""
        with fsutil.file_lock(self.lock):
            scan = self.scan()
            if name not in scan.names and name not in scan.damaged:
                raise self.not_found(f"no {self.kind} name {_printable(name)}")
            if name in scan.names:
                target = scan.names[name]
                if AUTO_NAME.fullmatch(name):
                    raise InvalidData(f"{name!r} is an automatic name; those are never removed")
                if last_name_matters and scan.index()[target] == [name]:
                    raise InvalidData(f"{name!r} is the last name of {self.kind} {target[:12]}; "
                                      "tag it first, or gc would delete it")
            else:
                target = ""
            if self.remote is not None:
                self.remote.release(self._key(name))
            os.unlink(self.folder / name)
            fsutil.fsync_dir(self.folder)
        return target

    def next_auto_name(self, scan: RefScan | None = None, taken: Sequence[str] = ()) -> str:
        """One past the highest ``vN`` of ``scan`` and of ``taken`` (names lost to others)."""
        scan = self.scan() if scan is None else scan
        numbers = [int(m.group(1)) for n in (*scan.names, *scan.damaged, *taken)
                   if (m := AUTO_NAME.fullmatch(n))]
        return f"v{max(numbers, default=0) + 1}"


def is_run_id(text: object) -> bool:
    return isinstance(text, str) and RUN_ID.fullmatch(text) is not None


def check_run_id(run_id: str, known: list[str]) -> str:
    """A run id is ``run-N``; anything else (a path, say) names no run."""
    if not isinstance(run_id, str) or not RUN_ID.fullmatch(run_id):
        raise RunNotFound(f"no run {_printable(run_id)}; runs are named run-1, run-2 …; known "
                          f"runs: {', '.join(known) or 'none'}")
    return run_id


def run_ids(folder: Path) -> list[str]:
    """The runs in ``folder`` (``runs/run-N.json``), in order."""
    found = [p.stem for p in folder.glob("run-*.json") if RUN_ID.fullmatch(p.stem)]
    return sorted(found, key=lambda n: int(n[4:]))


def next_run_id(folder: Path) -> str:
    """``run-N`` one past the highest run in ``folder``."""
    ids = run_ids(folder)
    return f"run-{int(ids[-1][4:]) + 1 if ids else 1}"


def _read_small(path: str, limit: int = 256) -> str:
    with open(path, "rb") as fh:
        data = fh.read(limit + 1)
    try:
        return data.decode("ascii")
    except UnicodeDecodeError:
        return ""


def _printable(text: object) -> str:
    """``repr`` that keeps control characters visible and long input short."""
    shown = repr(text)
    return shown if len(shown) <= 80 else shown[:77] + "…"
