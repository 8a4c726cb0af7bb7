"""Provenance as data: evaluation records, and the store's runs, policies and names as tables.

::

    evals/<id>.json   one evaluation: policy id, task, goals spec, seed, metrics (and the run and
                      step it belongs to); its id is the sha256 of that content

Every ``irpo-data eval`` and every evaluation inside a cycle writes one, so "how good was
pi2_star, on which goals, with which seed" is a query (``SELECT * FROM evals``), not a search
through logs. The tables here back the ``policies``, ``evals``, ``runs`` and ``names`` views of
``sql``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from irpo_data import fsutil
from irpo_data.manifest import code_version, is_id, now
from irpo_data.refs import RefScan, merged_index, run_ids

if TYPE_CHECKING:
    from irpo_data.store import Store

METRICS = ("success_rate", "return_mean", "return_std", "length_mean", "length_std", "episodes")


def record_eval(store: Store, *, policy: str, task: str, goals: str, seed: int,
                metrics: dict[str, Any], run: str | None = None, step: str | None = None
                ) -> dict[str, Any]:
    """Keep one evaluation of ``policy`` (an id) in the store; returns the record."""
    core = {"policy": policy, "task": task, "goals": goals, "seed": int(seed),
            "metrics": metrics, "run": run, "step": step}
    eid = hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()
    record = {"id": eid, **core, "created": now(), "code_version": code_version()}
    folder = store.root / "evals"
    folder.mkdir(exist_ok=True)
    if not (folder / f"{eid}.json").is_file():
        fsutil.write_atomic(folder / f"{eid}.json",
                            json.dumps(record, indent=2, sort_keys=True, default=str).encode())
    return record


def evals(store: Store) -> list[dict[str, Any]]:
    """Every evaluation record, oldest first (an unreadable file is skipped; verify names it)."""
    out = []
    for path in sorted((store.root / "evals").glob("*.json")):
        record = _read(path)
        if record is not None and is_id(record.get("id")) and record["id"] == path.stem:
            out.append(record)
    return sorted(out, key=lambda r: (r.get("created", ""), r["id"]))


def runs(store: Store) -> list[dict[str, Any]]:
    """Every run of ``runs/``: its id, state, task, iterations, steps done and the command
    that resumes it."""
    out = []
    tags = store.run_refs.scan().index()
    for run_id in run_ids(store.root / "runs"):
        run = _read(store.root / "runs" / f"{run_id}.json") or {}
        config = run.get("config") or {}
        status = run.get("status", "damaged") if run.get("id") == run_id else "damaged"
        out.append({
            "id": run_id, "names": tags.get(run_id, []), "status": status,
            "task": config.get("task"),
            "iterations": config.get("iterations"), "steps_done": len(run.get("steps") or []),
            "created": run.get("created"),
            "resume": (f"irpo-data cycle --resume {run_id} --store {store.root}"
                       if status == "running" else None),
        })
    return out


def read_run(store: Store, run_id: str) -> dict[str, Any]:
    from irpo_data.errors import Corrupted

    run = _read(store.root / "runs" / f"{run_id}.json")
    if run is None or run.get("id") != run_id:
        raise Corrupted(f"runs/{run_id}.json is damaged; it cannot be read or resumed")
    return run


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def provenance_tables(store: Store) -> dict[str, pa.Table]:
    """The ``policies``, ``evals``, ``runs``, ``names`` and ``sources`` tables of ``sql``, from
    one read of the ref folders."""
    versions, policies = store.version_refs.scan(), store.policies.refs_table.scan()
    index = merged_index(versions, policies)
    return {"policies": _policies_table(store, index, policies),
            "evals": _evals_table(store, index), "runs": _runs_table(store),
            "names": _names_table(versions, policies),
            "sources": _sources_table(versions, policies)}


def _evals_table(store: Store, index: dict[str, list[str]]) -> pa.Table:
    rows = [{"id": r["id"], "policy": r.get("policy"),
             "policy_name": (index.get(r.get("policy")) or [None])[0],
             "task": r.get("task"), "goals": r.get("goals"), "seed": r.get("seed"),
             "run": r.get("run"), "step": r.get("step"), "created": r.get("created"),
             **{m: _number(r.get("metrics", {}).get(m)) for m in METRICS},
             "metrics": json.dumps(r.get("metrics", {}), sort_keys=True, default=str)}
            for r in evals(store)]
    schema = pa.schema([("id", pa.string()), ("policy", pa.string()),
                        ("policy_name", pa.string()), ("task", pa.string()),
                        ("goals", pa.string()), ("seed", pa.int64()), ("run", pa.string()),
                        ("step", pa.string()), ("created", pa.string()),
                        *((m, pa.float64()) for m in METRICS), ("metrics", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) else None


def _policies_table(store: Store, index: dict[str, list[str]], scan: RefScan) -> pa.Table:
    rows = []
    for r in store.policies.list(scan):
        c = r.card
        rows.append({"id": r.id, "name": r.name, "names": list(r.names), "task": r.task,
                     "algo": c.get("algo"), "dataset": c.get("dataset"),
                     "dataset_name": (index.get(c.get("dataset")) or [None])[0],
                     "init": c.get("init"), "reference": c.get("reference"),
                     "created": c.get("created"),
                     "hyperparameters": json.dumps(c.get("hyperparameters", {}),
                                                   sort_keys=True, default=str)})
    schema = pa.schema([("id", pa.string()), ("name", pa.string()),
                        ("names", pa.list_(pa.string())), ("task", pa.string()),
                        ("algo", pa.string()), ("dataset", pa.string()),
                        ("dataset_name", pa.string()), ("init", pa.string()),
                        ("reference", pa.string()), ("created", pa.string()),
                        ("hyperparameters", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)


def _runs_table(store: Store) -> pa.Table:
    schema = pa.schema([("id", pa.string()), ("names", pa.list_(pa.string())),
                        ("status", pa.string()), ("task", pa.string()),
                        ("iterations", pa.int64()), ("steps_done", pa.int64()),
                        ("created", pa.string()), ("resume", pa.string())])
    return pa.Table.from_pylist(runs(store), schema=schema)


def _names_table(versions: RefScan, policies: RefScan) -> pa.Table:
    """Every name of a version or a policy: (kind, name, id)."""
    rows = [{"kind": "version", "name": n, "id": i} for n, i in versions.names.items()]
    rows += [{"kind": "policy", "name": n, "id": i} for n, i in policies.names.items()]
    schema = pa.schema([("kind", pa.string()), ("name", pa.string()), ("id", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)


def _sources_table(versions: RefScan, policies: RefScan) -> pa.Table:
    """One row per named version or policy as episodes record their producer
    (``source = 'policy:<id>'``), with its first name: ``JOIN sources USING (source)`` names
    the producer of each episode."""
    rows = []
    for kind, index in (("version", versions.index()), ("policy", policies.index())):
        rows += [{"source": f"{kind}:{i}", "source_name": names[0], "kind": kind, "id": i}
                 for i, names in index.items()]
    schema = pa.schema([("source", pa.string()), ("source_name", pa.string()),
                        ("kind", pa.string()), ("id", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)
