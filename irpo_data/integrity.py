"""``verify``: every file against its checksum; ``gc``: remove what no version references."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from irpo_data import fsutil

if TYPE_CHECKING:
    from irpo_data.store import Store, VerifyReport


def verify(store: Store) -> VerifyReport:
    """Check each named version: its manifest's id, its episodes file, each of its segments
    (sha256 = the file's name) and their Arrow copies. Files no version references are listed
    as leftovers (``gc`` removes them); they are not problems."""
    from irpo_data.policies import policy_id
    from irpo_data.store import VerifyReport, version_id

    report = VerifyReport()
    live_segments: set[str] = set()
    live_versions: set[str] = set()
    for name, vid in store.refs().items():
        folder = store.root / "versions" / vid
        if not (folder / "manifest.json").is_file():
            report.problems.append(f"refs/{name}: version {vid[:12]} is missing")
            continue
        if vid in live_versions:
            continue
        live_versions.add(vid)
        report.checked += 1
        try:
            manifest = json.loads((folder / "manifest.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            report.problems.append(f"{_rel(store, folder / 'manifest.json')}: unreadable")
            continue
        core = {k: v for k, v in manifest.items() if k not in ("id", "created", "code_version")}
        if manifest.get("id") != vid or version_id(core) != vid:
            report.problems.append(f"{_rel(store, folder / 'manifest.json')}: id does not match")
        for fname, sha in manifest.get("files", {}).items():
            _check(store, folder / fname, sha, report)
        live_segments.update(manifest.get("segments", []))
    for seg in sorted(live_segments):
        report.checked += 1
        _check(store, store.segment_path(seg), seg, report)
        cache = store.cache_path(seg)
        side = cache.with_name(cache.name + ".sha256")
        if cache.is_file() and side.is_file():
            _check(store, cache, side.read_text().strip(), report,
                   hint="a derived copy: `irpo-data gc --drop-cache` rebuilds it")
    for pid in sorted(set(_policy_refs(store).values())):
        report.checked += 1
        card_path = store.root / "policies" / pid / "card.json"
        if not card_path.is_file():
            report.problems.append(f"{_rel(store, card_path)}: missing")
            continue
        try:
            card = json.loads(card_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            report.problems.append(f"{_rel(store, card_path)}: unreadable")
            continue
        if card.get("id") != pid or policy_id(card) != pid:
            report.problems.append(f"{_rel(store, card_path)}: id does not match")
        for fname, sha in card.get("files", {}).items():
            _check(store, card_path.parent / fname, sha, report)
    leftovers = _unreferenced(store, live_versions, live_segments)
    report.leftovers = [_rel(store, p) for p in leftovers]
    return report


def _policy_refs(store: Store) -> dict[str, str]:
    from irpo_data.policies import PolicyRegistry

    return PolicyRegistry(store).refs()


def gc(store: Store, drop_cache: bool = False) -> list[str]:
    """Remove temporary files, unnamed versions, segments no version references, and Arrow
    copies without a segment (all of them with ``drop_cache``). Returns what was removed."""
    with fsutil.file_lock(store.root / "gc.lock"), fsutil.file_lock(store.root / "lock"):
        live_versions = set(store.refs().values())
        live_segments: set[str] = set()
        for vid in live_versions:
            path = store.root / "versions" / vid / "manifest.json"
            if path.is_file():
                live_segments.update(json.loads(path.read_text()).get("segments", []))
        doomed = _unreferenced(store, live_versions, live_segments)
        if drop_cache:
            doomed += sorted((store.root / "cache").glob("*"))
        removed = []
        for path in dict.fromkeys(doomed):
            if path.is_dir():
                # renamed first: a gc killed mid-delete leaves a .tmp-* leftover, never a half
                # folder under a version's own id that a later commit of it would reuse
                doomed_dir = fsutil.tmp_path(path.parent)
                os.replace(path, doomed_dir)
                shutil.rmtree(doomed_dir)
            elif path.exists():
                path.unlink()
            removed.append(_rel(store, path))
        return removed


def _unreferenced(store: Store, versions: set[str], segments: set[str]) -> list[Path]:
    root = store.root
    out: list[Path] = []
    for sub in ("segments", "versions", "refs", "refs/policies", "cache", "policies", "runs", "."):
        folder = root / sub
        if folder.is_dir():
            out += sorted(p for p in folder.iterdir() if p.name.startswith(fsutil.TMP_PREFIX))
    out += sorted(p for p in (root / "versions").iterdir()
                  if not p.name.startswith(fsutil.TMP_PREFIX) and p.name not in versions)
    out += sorted(p for p in (root / "segments").glob("*.parquet")
                  if not p.name.startswith(fsutil.TMP_PREFIX) and p.stem not in segments)
    policies = set(_policy_refs(store).values())
    if (root / "policies").is_dir():
        out += sorted(p for p in (root / "policies").iterdir()
                      if not p.name.startswith(fsutil.TMP_PREFIX) and p.name not in policies)
    out += sorted(p for p in (root / "cache").glob("*")
                  if not p.name.startswith(fsutil.TMP_PREFIX)
                  and p.name.split(".", 1)[0] not in segments)
    return out


def _check(store: Store, path: Path, sha: str, report: VerifyReport, hint: str = "") -> None:
    rel = _rel(store, path)
    if not path.is_file():
        report.problems.append(f"{rel}: missing")
    elif fsutil.sha256_file(path) != sha:
        report.problems.append(f"{rel}: checksum mismatch{'; ' + hint if hint else ''}")


def _rel(store: Store, path: Path) -> str:
    try:
        return str(path.relative_to(store.root))
    except ValueError:
        return str(path)
