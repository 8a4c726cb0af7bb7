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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irpo_data.base import fsutil
from irpo_data.core.manifest import code_version, now
from irpo_data.core.refs import RefScan, merged_index, run_ids

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore

METRICS = ("success_rate", "return_mean", "return_std", "length_mean", "length_std", "episodes")


def record_eval(store: StoreCore, *, policy: str, task: str, goals: str, seed: int,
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
    if store.remote is not None and not store.remote.has(f"evals/{eid}.json"):
        store.remote.keep(f"evals/{eid}.json", folder / f"{eid}.json")
    return record


INT64 = (-(2**63), 2**63 - 1)
RUN_STATUSES = ("running", "finished", "failed")


def eval_problem(record: Any, stem: str) -> str | None:
    """Why ``record`` (read from ``evals/<stem>.json``) is not an evaluation record, or None.

    Every field has its type, the seed fits an int64, the metrics are numbers or null, and the
    id is the sha256 of the content (:func:`record_eval`)."""
    if not isinstance(record, dict):
        return "not a JSON object"
    strings = ("policy", "task", "goals", "created")
    if any(not isinstance(record.get(k), str) for k in strings):
        return f"one of {', '.join(strings)} is not a string"
    if any(record.get(k) is not None and not isinstance(record.get(k), str)
           for k in ("run", "step")):
        return "run or step is neither a string nor null"
    seed = record.get("seed")
    if not _int(seed) or not INT64[0] <= seed <= INT64[1]:
        return f"its seed {str(seed)[:40]!r} is not a 64-bit integer"
    if not _metrics(record.get("metrics")):
        return "its metrics are not an object of numbers"
    core = {k: record.get(k) for k in ("policy", "task", "goals", "seed", "metrics", "run",
                                        "step")}
    digest = hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()
    if record.get("id") != stem or digest != stem:
        return "its content does not hash to its id"
    return None


def run_problem(run: Any, stem: str) -> str | None:
    """Why ``run`` (read from ``runs/<stem>.json``) is not a cycle's run record, or None: its id,
    a known status, a config object with a task name and a positive iteration count, and a list
    of step objects, each with an iteration, a kind and an output."""
    if not isinstance(run, dict):
        return "not a JSON object"
    if run.get("id") != stem:
        return "its id is not its file name"
    if run.get("status") not in RUN_STATUSES:
        return f"its status {str(run.get('status'))[:40]!r} is not one of " + \
            ", ".join(RUN_STATUSES)
    config = run.get("config")
    if not isinstance(config, dict) or not isinstance(config.get("task"), str):
        return "its config is not an object naming a task"
    iterations = config.get("iterations")
    if not _int(iterations) or not 1 <= iterations <= 10_000:
        return f"its config's iterations {str(iterations)[:40]!r} is not a count from 1"
    steps = run.get("steps", [])
    if not isinstance(steps, list) or not all(
            isinstance(st, dict) and _int(st.get("iteration")) and isinstance(st.get("kind"), str)
            for st in steps):
        return "its steps are not a list of step objects"
    if not all(_metrics(st["metrics"]) for st in steps if "metrics" in st):
        return "a step's metrics are not an object of numbers"
    return None


def _int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


NAMED_IN_METRICS = ("policy", "task")
"""The metrics' fields that hold text: a cycle's steps name the policy and task they scored."""


def _metrics(value: Any) -> bool:
    """Whether ``value`` is an evaluation's metrics: an object of numbers or nulls, besides the
    policy and task it names (any other string there, such as ``"abc"`` for a success rate, is
    what no writer of the store puts, and ``report`` would fail on it)."""
    return isinstance(value, dict) and all(
        v is None or isinstance(v, int | float) and not isinstance(v, bool)
        or k in NAMED_IN_METRICS and isinstance(v, str) for k, v in value.items())


def checkpoint_problem(state: Any, folder: Path) -> str | None:
    """Why ``state`` (a PPO checkpoint's ``state.json``) is not one, or None: an object of the
    checkpoint format whose counters are counts and whose tensor file has the sha256 it pins.
    (The trainer checks the rest against its run before it resumes.)"""
    if not isinstance(state, dict) or not str(state.get("format", "")).startswith(
            "irpo-ppo-checkpoint/"):
        return "not a PPO checkpoint's state"
    if not all(_int(state.get(k)) and state[k] >= 0
               for k in ("num_timesteps", "n_updates", "index", "warmup_steps_done")):
        return "a counter is missing or not a count"
    tensors = folder / "tensors.pt"
    if not tensors.is_file() or tensors.is_symlink() or \
            fsutil.sha256_file(tensors) != state.get("tensors_sha256"):
        return "tensors.pt is missing or not the file its state pins"
    return None


def damaged_records(store: StoreCore) -> list[tuple[str, str]]:
    """``(path, why)`` for every eval, run and PPO checkpoint record that does not parse as
    one; ``verify`` reports them, the tables of ``sql`` leave them out."""
    out = []
    for folder, check in (("evals", eval_problem), ("runs", run_problem)):
        for path in sorted((store.root / folder).glob("*.json")):
            why = _problem(path, check)
            if why is not None:
                out.append((f"{folder}/{path.name}", why))
    states = [*(store.root / "checkpoints").glob("*/state.json"),
              *(store.root / "runs").glob("*.ckpt/*/state.json")]
    for path in sorted(states):
        if path.parent.name.startswith(fsutil.TMP_PREFIX):  # unfinished: a leftover gc removes
            continue
        why = _problem(path, lambda state, stem, p=path: checkpoint_problem(state, p.parent))
        if why is not None:
            out.append((str(path.relative_to(store.root)), why))
    return out


def _problem(path: Path, check) -> str | None:
    try:
        record = fsutil.parse_json(fsutil.read_regular(path, fsutil.JSON_MAX_BYTES, False))
    except fsutil.NotRegular as e:
        return str(e).removeprefix(f"{path} ")
    except OSError as e:
        return f"unreadable ({e.strerror})"
    except (ValueError, UnicodeDecodeError) as e:
        return f"not JSON ({str(e).splitlines()[0][:80]})"
    return check(record, path.stem)


def evals(store: StoreCore, warn=None) -> list[dict[str, Any]]:
    """Every good evaluation record, oldest first; a damaged one is left out (``verify`` names
    it), and ``warn`` hears how many were."""
    out, left_out = [], 0
    for path in sorted((store.root / "evals").glob("*.json")):
        record = _read(path)
        if record is not None and eval_problem(record, path.stem) is None:
            out.append(record)
        else:
            left_out += 1
    if left_out and warn is not None:
        warn(f"{left_out} damaged evaluation record{'s' if left_out != 1 else ''} left out "
             "(irpo-data verify names them)")
    return sorted(out, key=lambda r: (r.get("created", ""), r["id"]))


def runs(store: StoreCore) -> list[dict[str, Any]]:
    """Every run of ``runs/``: its id, state, task, iterations, steps done and the command
    that resumes it."""
    out = []
    tags = store.run_refs.scan().index()
    for run_id in run_ids(store.root / "runs"):
        run = _read(store.root / "runs" / f"{run_id}.json") or {}
        if run_problem(run, run_id) is not None:  # listed, as damaged, with nothing read of it
            run = {}
        config = run.get("config") or {}
        status = run.get("status", "damaged")
        out.append({
            "id": run_id, "names": tags.get(run_id, []), "status": status,
            "task": config.get("task"),
            "iterations": config.get("iterations"), "steps_done": len(run.get("steps") or []),
            "created": run.get("created"),
            "resume": (f"irpo-data cycle --resume {run_id} --store {store.location}"
                       if status == "running" else None),
        })
    return out


def read_run(store: StoreCore, run_id: str) -> dict[str, Any]:
    from irpo_data.base.errors import Corrupted

    why = _problem(store.root / "runs" / f"{run_id}.json", run_problem)
    if why is not None:
        raise Corrupted(f"runs/{run_id}.json is damaged ({why}); it cannot be read or resumed")
    return _read(store.root / "runs" / f"{run_id}.json")


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = fsutil.parse_json(fsutil.read_regular(path, fsutil.JSON_MAX_BYTES, False))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


@dataclass(frozen=True)
class Rows:
    """A table as Python rows and each column's DuckDB type (``sql`` loads it without Arrow)."""

    columns: tuple[tuple[str, str], ...]
    rows: list[dict[str, Any]]


def provenance_tables(store: StoreCore, warn=None) -> dict[str, Rows]:
    """The ``policies``, ``evals``, ``runs``, ``names`` and ``sources`` tables of ``sql``, from
    one read of the ref folders; damaged records are left out and ``warn`` hears how many."""
    versions, policies = store.version_refs.scan(), store.policies.refs_table.scan()
    index = merged_index(versions, policies)
    return {"policies": _policies_table(store, index, policies, warn),
            "evals": _evals_table(store, index, warn), "runs": _runs_table(store),
            "names": _names_table(versions, policies),
            "sources": _sources_table(versions, policies)}


def _strings(*names: str) -> tuple[tuple[str, str], ...]:
    return tuple((n, "VARCHAR") for n in names)


EVAL_COLUMNS = (*_strings("id", "policy", "policy_name", "task", "goals"), ("seed", "BIGINT"),
                *_strings("run", "step", "created"), *((m, "DOUBLE") for m in METRICS),
                ("metrics", "VARCHAR"))
POLICY_COLUMNS = (*_strings("id", "name"), ("names", "VARCHAR[]"),
                  *_strings("task", "algo", "dataset", "dataset_name", "init", "reference",
                            "created", "hyperparameters"))
RUN_COLUMNS = (("id", "VARCHAR"), ("names", "VARCHAR[]"), *_strings("status", "task"),
               ("iterations", "BIGINT"), ("steps_done", "BIGINT"), *_strings("created", "resume"))


def _evals_table(store: StoreCore, index: dict[str, list[str]], warn=None) -> Rows:
    rows = [{"id": r["id"], "policy": r.get("policy"),
             "policy_name": (index.get(r.get("policy")) or [None])[0],
             "task": r.get("task"), "goals": r.get("goals"), "seed": r.get("seed"),
             "run": r.get("run"), "step": r.get("step"), "created": r.get("created"),
             **{m: _number(r.get("metrics", {}).get(m)) for m in METRICS},
             "metrics": json.dumps(r.get("metrics", {}), sort_keys=True, default=str)}
            for r in evals(store, warn)]
    return Rows(EVAL_COLUMNS, rows)


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) else None


def _policies_table(store: StoreCore, index: dict[str, list[str]], scan: RefScan,
                    warn=None) -> Rows:
    rows = []
    for r in store.policies.list(scan, warn):
        c = r.card
        rows.append({"id": r.id, "name": r.name, "names": list(r.names), "task": r.task,
                     "algo": c.get("algo"), "dataset": c.get("dataset"),
                     "dataset_name": (index.get(c.get("dataset")) or [None])[0],
                     "init": c.get("init"), "reference": c.get("reference"),
                     "created": c.get("created"),
                     "hyperparameters": json.dumps(c.get("hyperparameters", {}),
                                                   sort_keys=True, default=str)})
    return Rows(POLICY_COLUMNS, rows)


def _runs_table(store: StoreCore) -> Rows:
    return Rows(RUN_COLUMNS, runs(store))


def _names_table(versions: RefScan, policies: RefScan) -> Rows:
    """Every name of a version or a policy: (kind, name, id)."""
    rows = [{"kind": "version", "name": n, "id": i} for n, i in versions.names.items()]
    rows += [{"kind": "policy", "name": n, "id": i} for n, i in policies.names.items()]
    return Rows(_strings("kind", "name", "id"), rows)


def _sources_table(versions: RefScan, policies: RefScan) -> Rows:
    """One row per named version or policy as episodes record their producer
    (``source = 'policy:<id>'``), with its first name: ``JOIN sources USING (source)`` names
    the producer of each episode."""
    rows = []
    for kind, index in (("version", versions.index()), ("policy", policies.index())):
        rows += [{"source": f"{kind}:{i}", "source_name": names[0], "kind": kind, "id": i}
                 for i, names in index.items()]
    return Rows(_strings("source", "source_name", "kind", "id"), rows)
