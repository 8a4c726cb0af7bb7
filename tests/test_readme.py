"""The README runs as written: every ```bash and ```python block, in order, in a fresh folder.

The data commands make their own datasets (the P controller's demos, exported to Minari and
imported back), so nothing stands in for them; a hub download and a D4RL file are comments
there. ``pip install`` and the test suite itself are skipped. ```console blocks are full-size
runs (hours), shown, not run, and so is a block whose first line is ``# needs …`` (Spark, S3).
Both tests are slow (a minute, and most of an hour): the data blocks alone, then every block,
training included (train, eval, rollout, cycle, report, quickstart), with the check that every
Reach training example's PPO policy is better than the BC policy it started from (the attitude
ones, never worse: the README says they gain nothing at that budget).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRAINING = re.compile(r"irpo-data (train|eval|rollout|cycle|runs|report|quickstart"
                      r"|plot curves)\b")
SKIPPED = ("pip install", "minari download", "python -m pytest")


def blocks() -> list[tuple[str, str]]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```(bash|python)\n(.*?)```", text, re.S)


def commands(block: str) -> list[str]:
    """The block's commands: continuation lines joined, comments and skipped steps dropped."""
    out = []
    for line in block.replace("\\\n", " ").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(" && ")]
        parts = [p for p in parts if not p.startswith(SKIPPED)]
        if parts:
            out.append(" && ".join(parts))
    return out


def run_readme(tmp_path: Path, training: bool) -> list[tuple[str, float]]:
    """Run the README's blocks in order in ``tmp_path/work``: each command (or python block)
    with the seconds it took."""
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari"),
           "IRPO_STORE": "", "PYTHONPATH": str(ROOT)}
    env.pop("IRPO_STORE")
    ran = []
    for kind, block in blocks():
        if block.startswith("# needs "):
            continue
        if not training and TRAINING.search(block):
            continue
        steps = [block] if kind == "python" else commands(block)
        for cmd in steps:
            argv = [sys.executable, "-c", cmd] if kind == "python" else ["bash", "-c", cmd]
            began = time.monotonic()
            result = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True,
                                    timeout=3600)
            output = result.stdout + result.stderr
            assert result.returncode == 0 and "Traceback" not in output, (
                f"README command failed: {cmd}\n{output[-3000:]}")
            ran.append((cmd if kind == "bash" else "<python block>", time.monotonic() - began))
    return ran


@pytest.mark.slow  # a minute; each command has its own test under tests/cli
def test_the_readme_data_blocks_run_as_written(tmp_path):
    ran = [cmd for cmd, _ in run_readme(tmp_path, training=False)]
    assert any(c.startswith("irpo-data boost") for c in ran)
    made = [c for c in ran if c.startswith(("irpo-data demos", "irpo-data export minari p-",
                                             "irpo-data import minari local/"))]
    assert len(made) == 6, ran  # the datasets it imports are the ones it made
    assert "<python block>" in ran
    assert not any(TRAINING.search(c) for c in ran)


@pytest.mark.slow
def test_the_whole_readme_runs_as_written_and_every_reach_ppo_example_beats_its_start(tmp_path):
    """The README's blocks, every one as written; then :func:`check_the_training_examples`."""
    import irpo_data

    ran = run_readme(tmp_path, training=True)
    print("\nseconds  command")
    for cmd, seconds in ran:
        print(f"{seconds:7.0f}  {cmd[:150]}")
    assert any(c.startswith("irpo-data cycle") for c, _ in ran)
    check_the_training_examples(irpo_data.open_store(tmp_path / "work" / "irpo-store"))


def check_the_training_examples(store) -> None:
    """Every PPO policy the README's Reach training examples make (`train ppo`, the cycle's
    π_1*) is better than the BC policy it started from, π^0, evaluated again on the goals and
    seed its selection scored on, by the rank its selection used (success, then return on
    ties); a π* that kept π^0 fails. The quickstart's loop improves as a whole (its last
    iteration's best policy ≥ π_1^0 + 0.05 success) and no π_k* is worse than its π_k^0; the
    attitude examples, which the README says gain nothing at their budget, are held to what
    selection promises: never worse than π^0."""
    from irpo_train.algos.selection import selection_score
    from irpo_train.loop.cycle import quickstart_config
    from irpo_train.loop.train import evaluate_policy
    from irpo_train.report.report import report

    quick = quickstart_config()
    runs = [store.run(r["id"]) for r in store.runs()]
    quickstart = [r for r in runs if r["config"]["goals"] == quick.goals
                  and r["config"]["iterations"] == quick.iterations]
    assert len(quickstart) == 1, [r["id"] for r in runs]
    records = report(store, quickstart[0]["id"])[1:]
    print("quickstart:", [(r["bc_success"], r["ppo_success"]) for r in records])
    assert max(records[-1]["bc_success"], records[-1]["ppo_success"]) >= \
        records[0]["bc_success"] + 0.05, records
    ours = {s["output"] for s in quickstart[0]["steps"] if s["kind"] == "ppo"}
    trained = [r for r in store.policies.list() if r.card["algo"] == "kl_ppo"]
    assert sorted(r.task for r in trained) == ["attitude"] * 4 + ["reach"] * 5
    for record in trained:
        selection = record.card["selection"]
        goals, seed, rank = selection["select_goals"], selection["seed"], selection["rank"]
        start = selection_score(evaluate_policy(store, record.card["init"], goals=goals,
                                                seed=seed), rank)
        end = selection_score(evaluate_policy(store, record.id, goals=goals, seed=seed), rank)
        print(f"{record.name} ({record.task}): by {rank}, {start} -> {end} "
              f"on {selection['goals']} goals")
        if record.task == "reach" and record.id not in ours:
            assert not selection["kept_start"] and end > start, (record.name, start, end)
        else:
            assert end >= start, (record.name, start, end)
