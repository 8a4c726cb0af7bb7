"""The README runs as written: every ```bash and ```python block, in order, in a fresh folder.

Where a block needs what a hub would give (``minari download``, a D4RL file, a local Minari
dataset), small stand-ins written by the real libraries take its place; ``pip install`` and the
test suite itself are skipped. ```console blocks are full-size runs (hours), shown, not run, and
so is a block whose first line is ``# needs …`` (Spark, S3).
The blocks that train (demos, train, eval, rollout, cycle, report, quickstart) run in the slow
test only.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRAINING = re.compile(r"irpo-data (demos|train|eval|rollout|cycle|runs|report|quickstart"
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


def stand_ins(folder: Path, env: dict[str, str]) -> None:
    """The local datasets the README's commands name, written by minari and h5py."""
    sys.path.insert(0, str(ROOT))
    from tests.factories import reach_cell_goal
    from tests.irpo_data.interop.interop_factories import make_d4rl_file, make_minari_dataset

    os.environ["MINARI_DATASETS_PATH"] = env["MINARI_DATASETS_PATH"]
    for name, seed in (("reach-demos", 0), ("reach-more", 1)):
        made = make_minari_dataset(folder, 12, dict_obs=True, seed=seed, obs_dim=6,
                                   action_dim=3, dataset_id=f"local/{name}-v0",
                                   goal_of=lambda i, s=seed: reach_cell_goal(100 + 7 * i + s))
        shutil.copytree(made.path, folder / name)
    make_minari_dataset(folder, 4, seed=2, obs_dim=17, action_dim=6,
                        dataset_id="mujoco/halfcheetah/medium-v0")
    make_d4rl_file(folder, (20, 30, 25), obs_dim=17, action_dim=6,
                   name="halfcheetah_medium-v2.hdf5")


def run_readme(tmp_path: Path, training: bool) -> list[str]:
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari"),
           "IRPO_STORE": "", "PYTHONPATH": str(ROOT)}
    env.pop("IRPO_STORE")
    saved = os.environ.get("MINARI_DATASETS_PATH")
    try:
        stand_ins(tmp_path, env)
    finally:
        if saved is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = saved
    for name in ("reach-demos", "reach-more", "halfcheetah_medium-v2.hdf5"):
        shutil.move(str(tmp_path / name), work / name)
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
