"""Reproduction on Reach (slow; not in CI): IRPO against BC and fixed-KL PPO at equal PPO steps.

IRPO runs ``--iterations`` of Algorithm 1 with ``--ppo-steps`` PPO steps each. The fixed-KL
baseline (λ 0.1, KL to π_1^0) trains once from the same π_1^0 for iterations × ppo-steps, so both
spend the same PPO environment steps (IRPO's extra rollouts for D'_k are not counted, as in the
paper). BC is π_1^0 itself. All policies are evaluated deterministically on the same goals.
Printed next to the paper's Table 1 row for Reach (returns: BC −42.68, fixed −10.39, IRPO −5.32;
the demonstrator's D_E: 2621 trajectories of mean length 43.03 over the full grid).

    python bench/reproduce_reach.py [--goals grid] [--ppo-steps 50000] [--iterations 2]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import irpo_data
from irpo_train.cycle import CycleConfig, run_cycle
from irpo_train.report import report
from irpo_train.train import evaluate_policy, train_ppo_from

PAPER = {"bc": -42.68, "fixed": -10.39, "irpo": -5.32, "demos": 2621, "length": 43.03}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", default="grid")
    parser.add_argument("--ppo-steps", type=int, default=50_000)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--lam", type=float, default=0.1)
    parser.add_argument("--ppo-lr", type=float, default=None, help="default: Table 8's 1e-4")
    parser.add_argument("--value-warmup", type=int, default=25_600)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--store", default=None, help="keep the store here (else a temp dir)")
    args = parser.parse_args()
    root = Path(args.store) if args.store else Path(tempfile.mkdtemp(prefix="irpo-repro-"))
    started = time.perf_counter()
    try:
        store = irpo_data.init_store(root)
        config = CycleConfig(task="reach", iterations=args.iterations, goals=args.goals,
                             ppo_steps=args.ppo_steps, lambdas=[args.lam], ppo_lr=args.ppo_lr,
                             value_warmup=args.value_warmup, workers=args.workers)
        run = run_cycle(store, config, notify=lambda m: print(f"  {m}", flush=True))
        records = report(store, run["id"])
        bc = next(s for s in run["steps"] if s["kind"] == "bc" and s["iteration"] == 1)
        fixed = train_ppo_from(store, bc["output"], "reach", name="fixed_kl",
                               kl_coef=args.lam, learning_rate=args.ppo_lr,
                               total_timesteps=args.ppo_steps * args.iterations,
                               value_warmup_steps=config.value_warmup)
        fixed_eval = evaluate_policy(store, fixed.id, "reach", args.goals, workers=args.workers)
        minutes = (time.perf_counter() - started) / 60
        lr = f"{args.ppo_lr:g}" if args.ppo_lr else "1e-4 (Table 8)"
        print(f"\nReach, goals {args.goals}, {args.iterations} iterations x {args.ppo_steps} "
              f"PPO steps (value warm-up {args.value_warmup}, lr {lr}, λ {args.lam}); "
              f"{minutes:.1f} min on this machine")
        print("iter  demos  length  coverage   BC success/return   PPO success/return")
        for r in records:
            pol = ("" if r["iteration"] == 0 else
                   f"   {r['bc_success']:.3f} / {r['bc_return']:7.2f}"
                   f"     {r['ppo_success']:.3f} / {r['ppo_return']:7.2f}")
            print(f"{r['iteration']:4d}  {r['demos']:5d}  {r['demo_length_mean']:6.2f}  "
                  f"{r['coverage']:.4f}{pol}")
        last = records[-1]
        print(f"BC (π_1^0):              success {records[1]['bc_success']:.3f}, return "
              f"{records[1]['bc_return']:.2f}   (paper {PAPER['bc']})")
        print(f"fixed KL, same PPO steps: success {fixed_eval['success_rate']:.3f}, return "
              f"{fixed_eval['return_mean']:.2f}   (paper {PAPER['fixed']})")
        print(f"IRPO π_{args.iterations}*:               success {last['ppo_success']:.3f}, "
              f"return {last['ppo_return']:.2f}   (paper {PAPER['irpo']})")
        better = all(b["demo_length_mean"] <= a["demo_length_mean"] and
                     b["goals_covered"] >= a["goals_covered"]
                     for a, b in zip(records, records[1:], strict=False))
        print(f"D_k better than D_(k-1) at every k (no longer, no fewer cells): {better}")
        print(f"IRPO's policy at least as good as fixed KL (return): "
              f"{last['ppo_return'] >= fixed_eval['return_mean']}")
    finally:
        if not args.store:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
