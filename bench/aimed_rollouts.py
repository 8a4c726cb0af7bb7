"""Reach: do rollouts aimed at the cells the demos miss raise coverage and lower the demos'
length faster than rollouts over the whole grid, at equal env steps? (paper §5.6; slow)

The defaults are the quickstart's PPO settings (the authors' preset, lr 2e-5, BC 200 epochs).

From one D_0 (the P controller on ``--demo-goals`` cells), two cycles of ``--iterations``
run with the same settings but for where each D'_k is rolled out, each with the same env-step
budget per rollout (``--rollout-steps``, the cycle's ``rollout_steps``): ``grid`` tries cells of
the whole grid in a shuffled order until the budget is spent (``--rollout-goals grid``),
``aimed`` the cells D_{k-1} does not cover (``uncovered``). PPO's steps are the same too. It
prints each D_k's coverage and mean demo length, the env steps each arm's rollouts took, and the
ratio of the cells gained (aimed / grid) and the length lost.

    python bench/aimed_rollouts.py [--demo-goals sample:512] [--rollout-steps 16384]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import irpo_data
from irpo_train.loop.cycle import run_cycle
from irpo_train.report.report import report
from irpo_train.rollouts.rollout import ActorSpec, record
from irpo_train.task.cycle_config import CycleConfig


def arm(store, d0: str, rollout_goals: str, args) -> dict:
    config = CycleConfig(task="reach", iterations=args.iterations, start=d0, goals=args.eval_goals,
                         rollout_goals=rollout_goals, rollout_steps=args.rollout_steps,
                         total_timesteps=args.ppo_steps,
                         value_warmup_steps=args.value_warmup, learning_rate=args.ppo_lr,
                         bc_epochs=args.bc_epochs, preset=args.preset, workers=args.workers,
                         seed=args.seed)
    run = run_cycle(store, config)
    rollouts = [s for s in run["steps"] if s["kind"] == "rollout"]
    return {"rollout_goals": rollout_goals, "run": run["id"], "records": report(store, run["id"]),
            "rollout_episodes": sum(s["tried"] for s in rollouts),
            "rollout_env_steps": sum(s["env_steps"] for s in rollouts)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-goals", default="sample:512",
                        help="cells of D_0, the P controller's demos: sample:N, grid or keys:… of "
                        "the reach grid, sampled with --seed + 1000 (default: %(default)s)")
    parser.add_argument("--eval-goals", default="sample:128",
                        help="the cycles' goals: PPO trains on them, checkpoints are scored and "
                        "policies evaluated on them (sample:N, grid or keys:…; default: "
                        "%(default)s)")
    parser.add_argument("--rollout-steps", type=int, default=16_384,
                        help="env steps of each iteration's rollout, both arms "
                        "(default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=2,
                        help="IRPO iterations of each arm's cycle (default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=32_768,
                        help="PPO env steps per iteration, both arms (default: %(default)s)")
    parser.add_argument("--value-warmup", type=int, default=8_192,
                        help="value warm-up env steps of each PPO run (default: %(default)s)")
    parser.add_argument("--ppo-lr", type=float, default=2e-5,
                        help="PPO learning rate (default: %(default)s)")
    parser.add_argument("--preset", default="authors",
                        help="the reach card's PPO preset: paper, authors or tuned "
                        "(default: %(default)s)")
    parser.add_argument("--bc-epochs", type=int, default=200,
                        help="BC epochs of each iteration (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=1,
                        help="env processes for D_0, the rollouts, evaluations and checkpoint "
                        "scores (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the cycles' seed (goal samples, episodes, trainers); D_0 uses "
                        "--seed + 1000 (default: %(default)s)")
    parser.add_argument("--json", default=None,
                        help="write the arguments and both arms' records to this JSON file")
    args = parser.parse_args()
    store = irpo_data.init_store(Path(tempfile.mkdtemp(prefix="irpo-aimed-")) / "store")
    started = time.perf_counter()
    spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
    # D_0's cells are drawn apart from the grid arm's (seed + 1000): that arm samples the grid
    # anew each iteration with the cycle's seed + k
    d0, _ = record(store, "reach", spec, args.demo_goals, seed=args.seed + 1000,
                   workers=args.workers, op="demos", name="D0")
    arms = {"grid": arm(store, d0.id, "grid", args),
            "aimed": arm(store, d0.id, "uncovered", args)}
    print(f"\nReach, D_0 {len(d0)} demos on {args.demo_goals}, {args.iterations} iterations, "
          f"rollouts of {args.rollout_steps} env steps each ({args.ppo_steps} PPO steps per "
          "iteration)")
    print("arm    iter  demos  covered  length")
    for name, a in arms.items():
        for r in a["records"]:
            print(f"{name:6s} {r['iteration']:4d}  {r['demos']:5d}  {r['goals_covered']:7d}  "
                  f"{r['demo_length_mean']:6.2f}")
    gain = {n: a["records"][-1]["goals_covered"] - a["records"][0]["goals_covered"]
            for n, a in arms.items()}
    drop = {n: a["records"][0]["demo_length_mean"] - a["records"][-1]["demo_length_mean"]
            for n, a in arms.items()}
    for n, a in arms.items():
        print(f"{n} rollouts: {a['rollout_env_steps']} env steps, {a['rollout_episodes']} "
              "episodes")
    print(f"cells gained: grid {gain['grid']}, aimed {gain['aimed']}; ratio aimed/grid "
          f"{gain['aimed'] / max(gain['grid'], 1):.2f}")
    print(f"mean length lost: grid {drop['grid']:.2f}, aimed {drop['aimed']:.2f}")
    print(f"{(time.perf_counter() - started) / 60:.1f} min")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), **arms}, indent=2))


if __name__ == "__main__":
    main()
