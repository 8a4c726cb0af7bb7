"""The ``irpo-data`` commands that make a run, a version or a policy again, from what the store
recorded: a run's config (every option of ``cycle`` spelled out) and, for what a run started
from, the ops of its lineage with their parameters.

References are full ids: ids are content hashes, so a command that makes the same bytes again
makes the same id, and the next command finds it by that id.
"""

from __future__ import annotations

from typing import Any

from irpo_data.core.refs import run_ids
from irpo_data.ops.lineage import log
from irpo_train.base.shell import command
from irpo_train.replay.registry import OPS, no_command
from irpo_train.task.cycle_config import CycleConfig

CYCLE_FLAGS = (
    ("task", "--task"), ("iterations", "--iterations"), ("start", "--from"), ("f", "--f"),
    ("kl_coef", "--lambda"), ("preset", "--preset"), ("total_timesteps", "--ppo-steps"),
    ("value_warmup_steps", "--value-warmup"), ("learning_rate", "--ppo-lr"),
    ("envs", "--envs"), ("env_processes", "--env-processes"), ("ppo_goals", "--ppo-goals"),
    ("checkpoint_every", "--checkpoint-every"), ("select_every", "--select-every"),
    ("select_goals", "--select-goals"), ("log_std_floor", "--log-std-floor"),
    ("ppo_start", "--ppo-start"), ("bc_epochs", "--bc-epochs"), ("goals", "--goals"),
    ("rollout_goals", "--rollout-goals"),
    ("rollout_steps", "--rollout-steps"), ("workers", "--workers"), ("seed", "--seed"),
    ("device", "--device"), ("executor", "--executor"), ("select_by", "--select-by"))
"""CycleConfig's fields and the ``cycle`` options that set them."""


def cycle_command(config: dict[str, Any]) -> str:
    """The ``cycle`` command of a run's recorded config, every option given."""
    values = CycleConfig.from_record(config).__dict__
    words: list[Any] = ["cycle"]
    for field_name, flag in CYCLE_FLAGS:
        words += [flag, values[field_name]]
    return command(*words)


def run_commands(store, run: dict[str, Any], html: str = "report") -> list[str]:
    """The commands that make ``run`` again in a fresh store: what made its D_0 (another run,
    or the ops of its lineage), ``cycle`` with the run's config, then its report; comments
    (``#``) say what a command cannot carry."""
    lines: list[str] = []
    runs_made: list[str] = []
    _run_lines(store, run, lines, runs_made, set())
    lines.append(command("report", f"run-{len(runs_made)}", "--html", html))
    return lines


def _run_lines(store, run: dict[str, Any], lines: list[str], runs_made: list[str],
               seen: set[str]) -> None:
    if run["id"] in runs_made:
        return
    start = run["config"].get("start")
    if start:
        maker = _run_that_made(store, start, exclude=run["id"])
        if maker is not None:
            _run_lines(store, maker, lines, runs_made, seen)
        else:
            lines += [c for c in lineage_commands(store, start, seen) if c not in lines]
    if run["config"].get("value_warmup_steps") is None:
        lines.append("# value_warmup_steps is the preset's here: `cycle` has no option for it")
    lines.append(f"# {run['id']} (in the fresh store: run-{len(runs_made) + 1})")
    lines.append(cycle_command(run["config"]))
    runs_made.append(run["id"])


def _run_that_made(store, version_id: str, exclude: str) -> dict[str, Any] | None:
    """The earliest other run of the store whose steps wrote ``version_id``."""
    for rid in run_ids(store.root / "runs"):
        if rid == exclude:
            continue
        try:
            other = store.run(rid)
        except Exception:  # a damaged run file: its steps are not read
            continue
        if any(s.get("output") == version_id and s.get("kind") in ("demos", "boost")
               for s in other.get("steps", [])):
            return other
    return None


def lineage_commands(store, node_id: str, seen: set[str] | None = None) -> list[str]:
    """One command per op in the lineage of ``node_id``, oldest first (``seen``: ids made by
    earlier commands, skipped and extended)."""
    seen = set() if seen is None else seen
    entries = sorted(log(store, node_id), key=lambda e: -e["depth"])
    lines = []
    for entry in entries:
        if entry["id"] in seen:
            continue
        seen.add(entry["id"])
        lines.append(f"# {_name(entry) or entry['id'][:12]}: {entry['kind']} {entry['id']}")
        lines += node_command(store, entry)
    return lines


def _name(entry: dict[str, Any]) -> str | None:
    """A name to give (not an automatic vN)."""
    names = [n for n in entry.get("names") or [] if n]
    own = [n for n in names if not (n[:1] == "v" and n[1:].isdigit())]
    return own[0] if own else None


def node_command(store, entry: dict[str, Any]) -> list[str]:
    """The command that made one lineage node: its op's entry in
    :data:`irpo_train.replay.registry.OPS`, from the node's recorded parameters."""
    op = OPS.get(entry.get("op") or "")
    if op is None or op.kind != entry.get("kind"):
        return no_command(entry)
    return op.command(store, entry, _name(entry), _task(store, entry))


def _task(store, entry: dict[str, Any]) -> str | None:
    if entry["kind"] == "version":
        return store.get(entry["id"]).task
    if entry["kind"] == "policy":
        return store.policies.get(entry["id"]).task
    return None
