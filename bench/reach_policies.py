"""Reach policies against the paper (slow; not in CI): BC on the PID demos, KL-PPO's λ sweep.

1. D_E: the P controller over the full 4096-goal grid (paper: 2621 successes, mean length 43.03).
2. BC (Eq. 6, Table 7) on D_E, evaluated deterministically (paper Table 1, BC: return −42.68).
3. KL-PPO (Eq. 7) from the BC policy with λ in {1, 0.1, 0.01} at one stated budget, as the
   paper's Table 2 reports: KL to the reference at the end of training, and return. λ and the
   KL are in the preset's unit (``kl_reduction``; both presets: mean, nats per action dimension,
   the authors' unit).

    python bench/reach_policies.py [--preset paper] [--ppo-steps 50000] [--eval-goals sample:1024]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import irpo_data
from irpo_data.ops.stats import stats
from irpo_train.loop.train import evaluate_policy, train_bc_on, train_ppo_from
from irpo_train.rollouts.rollout import ActorSpec, record


def _demos_and_bc(root: Path, args):
    """D_E and BC on it; a kept ``--store`` that has them (named ``D_E`` and ``bc_D_E``) is
    reused, so that the sweep can run again on the same π^0."""
    if (root / "store.json").is_file():
        store = irpo_data.open_store(root)
        try:
            return store, store.get("D_E"), store.policies.get("bc_D_E")
        except irpo_data.base.errors.IrpoError:
            pass
    else:
        store = irpo_data.init_store(root)
    spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
    demos, _ = record(store, "reach", spec, args.demo_goals, workers=args.workers, op="demos",
                      name="D_E")
    return store, demos, train_bc_on(store, demos.id, "reach", name="bc_D_E")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-goals", default="grid",
                        help="cells of D_E, the P controller's demos: sample:N, grid or keys:… "
                        "of the reach grid (default: %(default)s)")
    parser.add_argument("--eval-goals", default="sample:1024",
                        help="goals of the deterministic evaluation of BC and each KL-PPO policy "
                        "(sample:N, grid or keys:…; default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=50_000,
                        help="PPO env steps of each λ's run (default: %(default)s)")
    parser.add_argument("--ppo-lr", type=float, default=None, help="default: Table 8's 1e-4")
    parser.add_argument("--lambdas", default="1,0.1,0.01",
                        help="the λ of each KL-PPO run, comma-separated, in the preset's "
                        "kl_reduction unit (default: %(default)s)")
    parser.add_argument("--preset", default="paper", help="the reach card's PPO preset "
                        "(paper, authors, tuned; default: %(default)s)")
    parser.add_argument("--value-warmup", type=int, default=None, help="default: the preset's")
    parser.add_argument("--json", default=None, help="write the rows here")
    parser.add_argument("--workers", type=int, default=2,
                        help="env processes for D_E and the evaluations (default: %(default)s)")
    parser.add_argument("--store", default=None,
                        help="keep the store here and reuse its D_E and bc_D_E (else a temp dir, "
                        "removed at the end)")
    args = parser.parse_args()
    root = Path(args.store) if args.store else Path(tempfile.mkdtemp(prefix="irpo-policies-"))
    started = time.perf_counter()
    try:
        store, demos, bc = _demos_and_bc(root, args)
        s = stats(demos)
        print(f"D_E over {args.demo_goals}: {s['episodes']} successful demos, mean length "
              f"{s['length_mean']:.2f} (paper: 2621 of 4096, 43.03)", flush=True)
        bc_eval = evaluate_policy(store, bc.id, "reach", args.eval_goals, workers=args.workers)
        print(f"BC on D_E, eval over {args.eval_goals}: success {bc_eval['success_rate']:.3f}, "
              f"return {bc_eval['return_mean']:.2f} ± {bc_eval['return_std']:.2f} "
              f"(paper BC: −42.68)", flush=True)
        lr = f"lr {args.ppo_lr:g}" if args.ppo_lr else "lr 1e-4 (Table 8)"
        print(f"KL-PPO from BC, {args.ppo_steps} env steps each, {lr}:")
        print(f"  preset {args.preset}; λ and KL in nats per action dimension (mean)")
        print("  λ       KL to ref   success   return")
        rows: list[dict] = []
        for lam in (float(x) for x in args.lambdas.split(",")):
            t0 = time.perf_counter()
            pol = train_ppo_from(store, bc.id, "reach", name=f"lam_{lam:g}", kl_coef=lam,
                                 preset=args.preset, total_timesteps=args.ppo_steps,
                                 value_warmup_steps=args.value_warmup,
                                 learning_rate=args.ppo_lr, checkpoint_every=0)
            rate = args.ppo_steps / (time.perf_counter() - t0)
            ev = evaluate_policy(store, pol.id, "reach", args.eval_goals, workers=args.workers)
            kl = [p["kl_to_ref"] for p in pol.card["curve"] if p.get("kl_to_ref") is not None]
            print(f"  {lam:<7g} {kl[-1] if kl else float('nan'):9.4f}   "
                  f"{ev['success_rate']:.3f}     {ev['return_mean']:.2f}   "
                  f"(training {rate:.0f} env steps/s)", flush=True)
            rows.append({"lambda": lam, "kl_to_ref_end": kl[-1] if kl else None,
                         "reduction": pol.card["lambda"]["reduction"], **ev})
            if args.json:
                Path(args.json).write_text(json.dumps({"args": vars(args), "bc": bc_eval,
                                                       "rows": rows}, indent=2))
        print(f"total {(time.perf_counter() - started) / 60:.1f} min on this machine")
    finally:
        if not args.store:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
