"""Policies in the store: artifact folders with a card, named like versions (no torch here).

::

    policies/<id>/card.json      trained on which version, from which policy, how, with what result
    policies/<id>/...            the trainer's artifact files (weights, their recipe)
    refs/policies/<name>         a name (pi1_0, pi1_star, …) -> policy id

A policy's id is the sha256 of its card's content (artifact checksums included). The trainer
writes the artifact into :meth:`PolicyRegistry.staging`, then :meth:`PolicyRegistry.commit`
checksums it, writes the card and publishes the folder and its name atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irpo_data.base import fsutil
from irpo_data.base.errors import (
    AmbiguousPolicy,
    Corrupted,
    IntegrityError,
    InvalidData,
    NameExists,
    PolicyNotFound,
)
from irpo_data.core.manifest import PLAIN_FILE, code_version, is_id, now
from irpo_data.core.refs import RefScan, RefTable
from irpo_data.core.remote import Remote
from irpo_data.core.segments import FileChecks, corrupted

VOLATILE = ("id", "name", "created", "code_version")


def policy_id(card: dict[str, Any]) -> str:
    """sha256 of the card without its volatile keys (id, name, created, code_version); the card
    lists every file's sha256, so the id pins the weights too."""
    core = {k: v for k, v in card.items() if k not in VOLATILE}
    return hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True)
class PolicyRecord:
    id: str
    card: dict[str, Any]
    folder: Path
    names: tuple[str, ...] = ()
    """Every name that points at this policy; the one it was looked up by comes first."""

    @property
    def name(self) -> str | None:
        """The name it was looked up by, else its first name, else the one it was made with."""
        return self.names[0] if self.names else self.card.get("name")

    @property
    def task(self) -> str | None:
        return self.card.get("task")


class PolicyRegistry:
    """The policies of the store at ``store_root``, whose files ``checks`` checks."""

    def __init__(self, store_root: Path, checks: FileChecks, remote: Remote | None = None):
        self.store_root = Path(store_root)
        self.checks = checks
        self.remote = remote  # a store on object storage: a policy goes there before its name
        self.root = self.store_root / "policies"
        self.refs_dir = self.store_root / "refs" / "policies"
        self.refs_table = RefTable(
            self.refs_dir, "policy", self._has_policy, lock=self.store_root / "lock",
            where=remote.url if remote is not None else str(self.store_root),
            not_found=PolicyNotFound, ambiguous=AmbiguousPolicy, remote=remote)

    def _has_policy(self, pid: str) -> bool:
        return os.path.isfile(self.root / pid / "card.json")

    def refs(self) -> dict[str, str]:
        """Every good policy name -> policy id."""
        return self.refs_table.read()

    def resolve(self, ref: str) -> str:
        """A policy name, full id or unique id prefix (≥ 4 characters) -> the policy id."""
        return self.refs_table.resolve(ref)

    def get(self, ref: str, scan: RefScan | None = None) -> PolicyRecord:
        """The policy ``ref`` names, with every name it has (``ref`` first if it is one);
        ``scan`` is one read of the names, for callers that look up many."""
        scan = self.refs_table.scan() if scan is None else scan
        pid = self.refs_table.resolve(ref, scan)
        names = sorted(n for n, p in scan.names.items() if p == pid)
        if ref in names:
            names = [ref] + [n for n in names if n != ref]
        return PolicyRecord(pid, self.read_card(pid, names), self.root / pid, tuple(names))

    def read_card(self, pid: str, names: list[str]) -> dict[str, Any]:
        """The card of policy ``pid``, checked against its id; :class:`Corrupted` otherwise."""
        card, why = self.card_problem(pid)
        if why is not None:
            raise corrupted(f"policies/{pid[:12]}…/card.json", why, names or [pid[:12]])
        return card

    def card_problem(self, pid: str) -> tuple[dict[str, Any] | None, str | None]:
        """(the card, None), or (None, why the card of ``pid`` cannot be trusted)."""
        path = self.root / pid / "card.json"
        why = self.checks.outside(path)
        if why is not None:
            return None, why
        try:
            card = fsutil.parse_json(fsutil.read_regular(path, fsutil.JSON_MAX_BYTES))
        except FileNotFoundError:
            return None, "missing"
        except fsutil.NotRegular as e:
            return None, str(e).removeprefix(f"{path} ")
        except (OSError, ValueError, UnicodeDecodeError):
            return None, "not JSON"
        why = _card_damage(card, pid)
        return (None, why) if why else (card, None)

    def list(self, scan: RefScan | None = None, warn=None) -> list[PolicyRecord]:
        """Every named policy whose card is whole, oldest first; a damaged one is left out
        (``verify`` names it) and ``warn`` hears how many were."""
        scan = self.refs_table.scan() if scan is None else scan  # read once for every record
        records, damaged = [], 0
        for pid in set(scan.names.values()):
            try:
                records.append(self.get(pid, scan))
            except Corrupted:
                damaged += 1
        if damaged and warn is not None:
            warn(f"{damaged} damaged polic{'ies' if damaged != 1 else 'y'} left out "
                 "(irpo-data verify names them)")
        return sorted(records, key=lambda r: (r.card.get("created", ""), r.id))

    def staging(self) -> Path:
        """An empty folder for a trainer to write an artifact into (gc removes it if abandoned)."""
        self.root.mkdir(exist_ok=True)
        tmp = fsutil.tmp_path(self.root)
        tmp.mkdir()
        return tmp

    def commit(self, staged: Path, card: dict[str, Any], name: str) -> PolicyRecord:
        """Checksum the staged artifact, add the card, publish it as ``name``."""
        self.refs_table.check_new(name)
        files = {p.name: fsutil.sha256_file(p) for p in sorted(staged.iterdir())
                 if p.name != "card.json"}
        core = {k: v for k, v in card.items() if k not in VOLATILE} | {"files": files}
        pid = policy_id(core)
        full = {"id": pid, "name": name, **core, "created": now(),
                "code_version": code_version()}
        (staged / "card.json").write_text(json.dumps(full, indent=2, sort_keys=True, default=str))
        if self.remote is not None:  # whole on the store before it is named, card last
            self.remote.publish_policy(staged, pid)
        self.refs_dir.mkdir(parents=True, exist_ok=True)
        final = self.root / pid
        with fsutil.file_lock(self.store_root / "lock"):
            try:  # taken since the check above (a second writer): the policy is still kept
                self.refs_table.check_new(name)
                taken = None
            except NameExists as e:
                taken = e
            if final.is_dir() and not final.is_symlink() and self._intact(pid):
                shutil.rmtree(staged)
            else:
                if final.is_symlink():
                    final.unlink()
                elif final.exists():  # a damaged folder of this id: the new one replaces it
                    doomed = fsutil.tmp_path(self.root)
                    os.replace(final, doomed)
                    shutil.rmtree(doomed, ignore_errors=True)
                fsutil.publish(staged, final)
            if taken is None:
                try:
                    self.refs_table.name_locked(name, pid, self.refs_table.scan())
                except NameExists as e:  # taken on object storage by another writer meanwhile
                    taken = str(e)
            if taken is not None:  # kept under a name of its own: gc removes unnamed policies
                kept = None
                with contextlib.suppress(NameExists, InvalidData):
                    kept = self._kept_name(name, pid)
                shown = f"{kept} ({pid})" if kept else pid
                raise NameExists(f"{taken}; the policy is kept as {shown}: name it with "
                                 f"`irpo-data tag {kept or pid} NAME`")
        return self.get(name)  # the same weights and card trained again: one policy, two names

    def _kept_name(self, name: str, pid: str) -> str:
        """Under the naming lock: a name for policy ``pid`` whose own name a second writer took,
        the names it has already if any, else ``<name>-<id prefix>``."""
        scan = self.refs_table.scan()
        if scan.index().get(pid):
            return scan.index()[pid][0]
        kept = f"{name[:54]}-{pid[:8]}"
        return self.refs_table.name_locked(kept, pid, scan)

    def _intact(self, pid: str) -> bool:
        try:
            card = self.read_card(pid, [])
        except Corrupted:
            return False
        return all(self.checks.problem(self.root / pid / f, sha) is None
                   for f, sha in card["files"].items())

    def next_name(self, prefix: str) -> str:
        """``prefix`` if free, else ``prefix_2``, ``prefix_3`` …"""
        scan = self.refs_table.scan()
        taken = {n.lower() for n in (*scan.names, *scan.damaged)}
        if prefix.lower() not in taken:
            return prefix
        n = 2
        while f"{prefix}_{n}".lower() in taken:
            n += 1
        return f"{prefix}_{n}"


def _card_damage(card: Any, pid: str) -> str | None:
    """Why ``card`` is not the card of policy ``pid`` (None when it is)."""
    if not isinstance(card, dict):
        return f"a JSON {type(card).__name__}, not an object"
    files = card.get("files")
    if not isinstance(files, dict) or not all(
            isinstance(k, str) and PLAIN_FILE.fullmatch(k) and is_id(v) for k, v in files.items()):
        return "its files are not plain names with checksums"
    if card.get("id") != pid or policy_id(card) != pid:
        return "its content does not hash to its id"
    return None


RECORD_FILE = "policy.json"
"""The file of a policy folder that records its weights' file, checksum and size."""


def _weights_size(record: Path) -> dict[str, int]:
    """{weights file: bytes} as a policy's (checked) ``policy.json`` records it; empty where it
    records none."""
    try:
        weights = fsutil.parse_json(record.read_bytes()).get("weights", {})
        return {str(weights["file"]): int(weights["bytes"])}
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return {}


def check_policy_files(folder: str | Path) -> None:
    """Refuse (:class:`IntegrityError`, one line) a policy folder whose files are not the ones
    its card pins: the card must hash to the folder's name (the policy id) and every file it
    lists must be a plain file of that sha256. Every load of a stored policy calls this, so
    weights copied in from another policy are never used under this policy's id."""
    folder = Path(folder)
    label = f"policies/{folder.name[:12]}…" if is_id(folder.name) else str(folder)
    try:
        card = fsutil.parse_json(fsutil.read_regular(folder / "card.json", fsutil.JSON_MAX_BYTES))
    except FileNotFoundError:
        raise IntegrityError(f"{label}: card.json is missing; refused") from None
    except fsutil.NotRegular as e:
        raise IntegrityError(f"{label}/card.json: {e}; refused") from None
    except (OSError, ValueError, UnicodeDecodeError):
        raise IntegrityError(f"{label}/card.json is not JSON; refused") from None
    # in a store the folder is named by the id; a policy copied out keeps its card's own id
    pid = folder.name if is_id(folder.name) else (card.get("id") if isinstance(card, dict)
                                                  else None)
    why = _card_damage(card, str(pid))
    if why is not None:
        raise IntegrityError(f"{label}/card.json: {why}; refused")
    sizes: dict[str, int] = {}  # what the checked policy.json says the weights hold
    for name, sha in sorted(card["files"].items(), key=lambda kv: kv[0] != RECORD_FILE):
        path = folder / name
        try:
            st = os.lstat(path)
        except OSError:
            raise IntegrityError(f"{label}/{name} is missing; refused") from None
        if not stat.S_ISREG(st.st_mode):
            raise IntegrityError(f"{label}/{name} is {fsutil.file_kind(st.st_mode)}, not a "
                                 "plain file; refused")
        if name == RECORD_FILE and st.st_size > fsutil.JSON_MAX_BYTES:
            raise IntegrityError(f"{label}/{name} holds {st.st_size:,} bytes, more than a record "
                                 f"may ({fsutil.JSON_MAX_BYTES:,}); refused")
        if name in sizes and st.st_size != sizes[name]:
            gap = st.st_size - sizes[name]
            raise IntegrityError(f"{label}/{name} holds {abs(gap):,} bytes "
                                 f"{'more' if gap > 0 else 'less'} than its policy.json records: "
                                 "the file is corrupt or was swapped; refused")
        if fsutil.sha256_file(path) != sha:
            raise IntegrityError(f"{label}/{name} does not match the sha256 its card pins: the "
                                 "file is corrupt or was swapped; refused")
        if name == RECORD_FILE:
            sizes = _weights_size(path)
