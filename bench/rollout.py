"""Recorded rollouts against raw ``env.step`` with the same actor, as ratios in one run.

For each task: the demonstrator over the same seeded goals (a) stepping the environment with no
recording, single process (the baseline), (b) recorded into a new version on one worker and
(c) on two workers. Targets: (b)/(a) >= 0.9, (c)/(a) >= 1.7.

    python bench/rollout.py [--goals 256] [--tasks reach,attitude]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import irpo_data
from irpo_data.task.card import load_task
from irpo_train.rollouts.rollout import ActorSpec, record
from irpo_train.task.task import choose_goals
from irpo_train.tasks import make_demonstrator, make_env


def raw_steps_per_second(task: str, keys: np.ndarray, seed: int) -> float:
    card = load_task(task)
    env = make_env(task)
    demo = make_demonstrator(task, "pid")
    steps = 0
    start = time.perf_counter()
    for key, goal in zip(keys, card.grid.centers(keys).astype(np.float32), strict=True):
        demo.reset()
        obs, _ = env.reset(seed=seed + int(key), options={"goal": goal})
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(demo(obs))
            steps += 1
            done = terminated or truncated
    seconds = time.perf_counter() - start
    env.close()
    return steps / seconds


def recorded_steps_per_second(task: str, goals: str, seed: int, workers: int, root: Path) -> float:
    store = irpo_data.init_store(root)
    start = time.perf_counter()
    _, stats = record(store, task, ActorSpec("demonstrator", "pid", "demonstrator:pid"), goals,
                      seed=seed, keep="all", workers=workers)
    return stats.steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=256,
                        help="goal cells per task, sample:N of its grid drawn with seed 0 "
                        "(default: %(default)s)")
    parser.add_argument("--tasks", default="reach,attitude",
                        help="the tasks to time, comma-separated (default: %(default)s)")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="irpo-bench-rollout-"))
    try:
        for task in args.tasks.split(","):
            goals = f"sample:{args.goals}"
            keys = choose_goals(load_task(task), goals, seed=0)
            raw = raw_steps_per_second(task, keys, 0)
            one = recorded_steps_per_second(task, goals, 0, 1, tmp / f"{task}-1")
            two = recorded_steps_per_second(task, goals, 0, 2, tmp / f"{task}-2")
            print(f"{task}: raw env.step {raw:,.0f} steps/s; recorded, 1 worker {one:,.0f} "
                  f"steps/s ({one / raw:.2f}x raw, target >= 0.9x); 2 workers {two:,.0f} steps/s "
                  f"({two / raw:.2f}x raw, target >= 1.7x)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
