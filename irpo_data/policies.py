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

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irpo_data import fsutil
from irpo_data.errors import AmbiguousVersion, NameExists, VersionNotFound

if TYPE_CHECKING:
    from irpo_data.store import Store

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
    def __init__(self, store: Store):
        self.store = store
        self.root = store.root / "policies"
        self.refs_dir = store.root / "refs" / "policies"

    def refs(self) -> dict[str, str]:
        if not self.refs_dir.is_dir():
            return {}
        return {p.name: p.read_text().strip() for p in sorted(self.refs_dir.iterdir())
                if p.is_file() and not p.name.startswith(fsutil.TMP_PREFIX)}

    def resolve(self, ref: str, refs: dict[str, str] | None = None) -> str:
        refs = self.refs() if refs is None else refs
        if ref in refs:
            return refs[ref]
        ids = set(refs.values())
        hits = sorted(i for i in ids if i == ref or (len(ref) >= 4 and i.startswith(ref)))
        if len(hits) == 1:
            return hits[0]
        if hits:
            raise AmbiguousVersion(f"policy prefix {ref!r} is ambiguous: "
                                   + ", ".join(h[:12] for h in hits))
        known = ", ".join(refs) or "none yet"
        raise VersionNotFound(f"no policy {ref!r} in {self.store.root}; known policies: {known}")

    def get(self, ref: str, refs: dict[str, str] | None = None) -> PolicyRecord:
        refs = self.refs() if refs is None else refs
        pid = self.resolve(ref, refs)
        folder = self.root / pid
        card_path = folder / "card.json"
        if not card_path.is_file():
            raise VersionNotFound(f"policy {ref!r} ({pid[:12]}) has no card; run verify")
        names = sorted(n for n, p in refs.items() if p == pid)
        if ref in names:
            names = [ref] + [n for n in names if n != ref]
        return PolicyRecord(pid, json.loads(card_path.read_text()), folder, tuple(names))

    def list(self) -> list[PolicyRecord]:
        refs = self.refs()  # read once for every record
        records = [self.get(pid, refs) for pid in set(refs.values())]
        return sorted(records, key=lambda r: (r.card.get("created", ""), r.id))

    def staging(self) -> Path:
        """An empty folder for a trainer to write an artifact into (gc removes it if abandoned)."""
        self.root.mkdir(exist_ok=True)
        tmp = fsutil.tmp_path(self.root)
        tmp.mkdir()
        return tmp

    def commit(self, staged: Path, card: dict[str, Any], name: str) -> PolicyRecord:
        """Checksum the staged artifact, add the card, publish it as ``name``."""
        from irpo_data.store import NAME_RE, _now, code_version

        if not NAME_RE.match(name):
            raise NameExists(f"invalid policy name {name!r}")
        if (self.refs_dir / name).exists():
            raise NameExists(f"policy name {name!r} is taken; pick another with --name")
        files = {p.name: fsutil.sha256_file(p) for p in sorted(staged.iterdir())
                 if p.name != "card.json"}
        core = {k: v for k, v in card.items() if k not in VOLATILE} | {"files": files}
        pid = policy_id(core)
        full = {"id": pid, "name": name, **core, "created": _now(),
                "code_version": code_version()}
        (staged / "card.json").write_text(json.dumps(full, indent=2, sort_keys=True, default=str))
        self.refs_dir.mkdir(parents=True, exist_ok=True)
        final = self.root / pid
        with fsutil.file_lock(self.store.root / "lock"):
            if (self.refs_dir / name).exists():
                raise NameExists(f"policy name {name!r} is taken; pick another with --name")
            if final.exists():
                shutil.rmtree(staged)
            else:
                fsutil.publish(staged, final)
            fsutil.write_atomic(self.refs_dir / name, pid.encode())
        return self.get(name)  # the same weights and card trained again: one policy, two names

    def next_name(self, prefix: str) -> str:
        """``prefix`` if free, else ``prefix_2``, ``prefix_3`` …"""
        refs = self.refs()
        if prefix not in refs:
            return prefix
        n = 2
        while f"{prefix}_{n}" in refs:
            n += 1
        return f"{prefix}_{n}"
