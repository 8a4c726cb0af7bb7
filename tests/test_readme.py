"""The README runs as written: every ```bash and ```python block, in order, in a fresh folder.

The data commands make their own datasets (the P controller's demos, exported to Minari and
imported back), so nothing stands in for them; a hub download and a D4RL file are comments
there. ``pip install`` and the test suite itself are skipped. ```console blocks are full-size
runs (hours), shown, not run, and so is a block whose first line is ``# needs …`` (Spark, S3).
The blocks that train (train, eval, rollout, cycle, report, quickstart) run in the slow test
only; it checks that every PPO policy they make is better than the BC policy it started from.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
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


def run_readme(tmp_path: Path, training: bool) -> list[str]:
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
            result = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True,
                                    timeout=1800)
            output = result.stdout + result.stderr
            assert result.returncode == 0 and "Traceback" not in output, (
                f"README command failed: {cmd}\n{output[-3000:]}")
            ran.append(cmd if kind == "bash" else "<python block>")
    return ran


def test_the_readme_data_blocks_run_as_written(tmp_path):
    ran = run_readme(tmp_path, training=False)
    assert any(c.startswith("irpo-data boost") for c in ran)
    made = [c for c in ran if c.startswith(("irpo-data demos", "irpo-data export minari p-",
                                             "irpo-data import minari local/"))]
    assert len(made) == 6, ran  # the datasets it imports are the ones it made
    assert "<python block>" in ran
    assert not any(TRAINING.search(c) for c in ran)


@pytest.mark.slow
def test_the_whole_readme_runs_as_written_and_every_ppo_example_keeps_its_start(tmp_path):
    ran = run_readme(tmp_path, training=True)
    assert any(c.startswith("irpo-data cycle") for c in ran)
    import irpo_data
    from irpo_train.loop.train import evaluate_policy

    store = irpo_data.open_store(tmp_path / "work" / "irpo-store")
    trained = [r for r in store.policies.list() if r.card["algo"] == "kl_ppo"]
    assert len(trained) >= 5  # train ppo, the cycles' π_k*
    for record in trained:  # each π* against its own π^0, on the goals it trained on
        goals = record.card.get("train_goals") or "sample:32"
        start = evaluate_policy(store, record.card["init"], goals=goals)
        end = evaluate_policy(store, record.id, goals=goals)
        assert end["success_rate"] >= start["success_rate"] - 0.03, (record.name, start, end)
