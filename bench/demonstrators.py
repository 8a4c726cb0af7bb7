"""How good are the demonstrators D_E? Success, episode length and failure modes per task.

    python bench/demonstrators.py                    # both tasks (reach: full grid, ~4 min)
    python bench/demonstrators.py --task attitude --cells 300 --seed 0
    python bench/demonstrators.py --task reach --cells 256 --seed 0

Reach is compared with the paper (App. C.2.3: 2621 of 4096 goals, mean length 43.03). Attitude
runs the PID on ``--cells`` grid cells drawn without replacement by ``numpy.random.default_rng
(seed)`` and breaks the outcome down by region of the goal (μ sign and size, v low/high).
Lengths are means over successful episodes; the demonstrator's episode stops at the env's
termination or its time limit.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from irpo_data.task.card import load_task
from irpo_train.tasks import make_demonstrator, make_env

PAPER_REACH = (2621, 43.03)


def sample_cells(task: str, cells: int | None, seed: int) -> np.ndarray:
    """All grid centres (``cells`` None) or ``cells`` of them drawn without replacement."""
    grid = load_task(task).grid
    if cells is None or cells >= grid.size:
        return grid.centers()
    keys = np.random.default_rng(seed).choice(grid.size, cells, replace=False)
    return grid.centers(np.sort(keys))


def run(task: str, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Fly the task's PID to each goal: (success, length, outcome) per goal, where outcome is
    info['termination'] where the env gives one, else "success" or "timeout"."""
    env, pilot = make_env(task), make_demonstrator(task, "pid")
    success, length, outcome = [], [], []
    for goal in goals:
        obs, info = env.reset(seed=0, options={"goal": goal})
        pilot.reset()
        t, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(pilot(obs))
            t += 1
        success.append(bool(info["is_success"]))
        length.append(t)
        outcome.append(info.get("termination") or ("success" if success[-1] else "timeout"))
    env.close()
    return np.array(success), np.array(length), outcome


def _row(name: str, mask: np.ndarray, success: np.ndarray, length: np.ndarray,
         outcome: np.ndarray) -> str:
    n = int(mask.sum())
    if n == 0:
        return f"{name:<28} {0:>5}"
    ok = success[mask]
    mean_len = f"{length[mask][ok].mean():7.1f}" if ok.any() else "      -"
    counts = {k: int((outcome[mask] == k).sum()) for k in ("crash", "extreme_state", "timeout")}
    return (f"{name:<28} {n:>5} {ok.mean():8.1%} {mean_len} {counts['crash'] / n:7.1%} "
            f"{counts['extreme_state'] / n:8.1%} {counts['timeout'] / n:8.1%}")


def bench_reach(cells: int | None, seed: int) -> None:
    goals = sample_cells("reach", cells, seed)
    t0 = time.perf_counter()
    success, length, _ = run("reach", goals)
    dt = time.perf_counter() - t0
    n_ok, mean_len = int(success.sum()), float(length[success].mean())
    print(f"reach: {n_ok} of {len(goals)} goals succeed ({n_ok / len(goals):.1%}), mean length "
          f"{mean_len:.2f} steps; {length.sum() / dt:.0f} env steps/s")
    if len(goals) == load_task("reach").grid.size:
        print(f"  paper: {PAPER_REACH[0]} of 4096, mean length {PAPER_REACH[1]}; ratio "
              f"{n_ok / PAPER_REACH[0]:.4f} (successes), {mean_len / PAPER_REACH[1]:.4f} (length)")


def bench_attitude(cells: int, seed: int) -> None:
    goals = sample_cells("attitude", cells, seed)
    t0 = time.perf_counter()
    success, length, outcome_list = run("attitude", goals)
    dt = time.perf_counter() - t0
    outcome = np.array(outcome_list)
    v, mu, chi = goals.T
    print(f"attitude PID on {len(goals)} cells (seed {seed}): {length.sum() / dt:.0f} agent "
          f"steps/s with the controller")
    print(f"{'region':<28} {'cells':>5} {'success':>8} {'length':>7} {'crash':>7} "
          f"{'extreme':>8} {'timeout':>8}")
    regions = [
        ("all", np.ones(len(goals), bool)),
        ("mu <= -45 (steep dive)", mu <= -45),
        ("-45 < mu < 0 (dive)", (mu > -45) & (mu < 0)),
        ("mu = 0 (level)", mu == 0),
        ("0 < mu < 45 (climb)", (mu > 0) & (mu < 45)),
        ("mu >= 45 (steep climb)", mu >= 45),
        ("v <= 150 (slow)", v <= 150),
        ("160 <= v <= 240", (v >= 160) & (v <= 240)),
        ("v >= 250 (fast)", v >= 250),
        ("slow steep dive", (v <= 150) & (mu <= -45)),
        ("fast steep climb", (v >= 250) & (mu >= 45)),
        ("|chi| <= 90", np.abs(chi) <= 90),
        ("|chi| > 90", np.abs(chi) > 90),
    ]
    for name, mask in regions:
        print(_row(name, mask, success, length, outcome))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["reach", "attitude", "all"], default="all",
                        help="the task whose PID demonstrator runs; all: reach, then attitude "
                        "(default: %(default)s)")
    parser.add_argument("--cells", type=int, default=None,
                        help="cells to sample (default: reach all 4096, attitude 300)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the cell sample, numpy.random.default_rng(seed) "
                        "(default: %(default)s)")
    args = parser.parse_args()
    if args.task in ("reach", "all"):
        bench_reach(args.cells, args.seed)
    if args.task in ("attitude", "all"):
        bench_attitude(args.cells or 300, args.seed)


if __name__ == "__main__":
    main()
