"""Which KL-PPO setting moves the Reach policy (slow; not in CI).

From one BC policy (π^0, trained on the P controller's demos over ``--demo-goals``), runs KL-PPO
once per ``--variant`` (a preset with ``key=value`` overrides of ``KLPPOConfig``) and evaluates
π^0 and every π* deterministically on the same ``--eval-goals``. Every variant starts from the
same π^0 and seed, so the differences are the settings'. Prints a table and writes JSON::

    python bench/ppo_levers.py --variant "authors" --variant "authors kl_coef=0.03" \\
        --json bench/results/levers.json

A variant's first word is the preset (``paper`` or ``authors``); ``total_timesteps`` and
``value_warmup_steps`` default to ``--ppo-steps`` and ``--warmup``. ``--store`` keeps the store
(and so π^0 and D_0) for a later call with other variants.
"""

from __future__ import annotations

import argparse
import ast
import json
import tempfile
import time
from pathlib import Path

import irpo_data
from irpo_train.loop.train import evaluate_policy, train_bc_on, train_ppo_from
from irpo_train.rollouts.rollout import ActorSpec, record


def _parse_variant(text: str, args) -> tuple[str, dict]:
    preset, *pairs = text.split()
    overrides = {"total_timesteps": args.ppo_steps, "value_warmup_steps": args.warmup,
                 "checkpoint_every": 0, "seed": args.seed}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    return preset, overrides


def _base_policy(store, args) -> str:
    try:
        return store.policies.get("levers_bc").id
    except irpo_data.base.errors.IrpoError:
        pass
    spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
    d0, _ = record(store, "reach", spec, args.demo_goals, seed=args.seed, workers=args.workers,
                   op="demos")
    return train_bc_on(store, d0.id, "reach", seed=args.seed + 1, name="levers_bc").id


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", action="append", required=True,
                        help="a preset of the reach card, then key=value overrides of "
                        "KLPPOConfig, e.g. \"authors kl_coef=0.03\"; repeat for more")
    parser.add_argument("--demo-goals", default="grid",
                        help="cells of D_0, the P controller's demos π^0 is trained on "
                        "(sample:N, grid or keys:… of the reach grid; default: %(default)s)")
    parser.add_argument("--eval-goals", default="sample:512",
                        help="goals of the deterministic evaluation of π^0 and every π* "
                        "(sample:N, grid or keys:…; default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=300_000,
                        help="PPO env steps of each variant, total_timesteps unless it sets its "
                        "own (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=50_000,
                        help="value warm-up env steps, value_warmup_steps unless the variant sets "
                        "its own (default: %(default)s)")
    parser.add_argument("--select-every", type=int, default=0,
                        help="score checkpoints every N PPO env steps on 128 sampled goals and "
                        "keep the best; 0 keeps the last (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of D_0 and every variant's PPO; BC uses --seed + 1 "
                        "(default: %(default)s)")
    parser.add_argument("--workers", type=int, default=1,
                        help="env processes for D_0 and the evaluations (default: %(default)s)")
    parser.add_argument("--store", default=None,
                        help="keep the store here, for a later call to reuse its π^0 "
                        "(levers_bc); else a temp dir")
    parser.add_argument("--json", default=None,
                        help="write the arguments and the rows to this JSON file, after each "
                        "variant")
    args = parser.parse_args()
    root = Path(args.store) if args.store else Path(tempfile.mkdtemp(prefix="irpo-levers-"))
    store = irpo_data.init_store(root) if not (root / "store.json").exists() \
        else irpo_data.open_store(root)
    bc = _base_policy(store, args)
    rows = [{"variant": "BC (π^0)", "minutes": 0.0,
             **evaluate_policy(store, bc, "reach", args.eval_goals, workers=args.workers)}]
    print(f"BC: success {rows[0]['success_rate']:.3f}, return {rows[0]['return_mean']:.2f}",
          flush=True)
    for text in args.variant:
        preset, overrides = _parse_variant(text, args)
        started = time.perf_counter()
        policy = train_ppo_from(store, bc, "reach", preset=preset,
                                select_every=args.select_every, **overrides)
        minutes = (time.perf_counter() - started) / 60
        metrics = evaluate_policy(store, policy.id, "reach", args.eval_goals,
                                  workers=args.workers)
        curve = [c for c in policy.card["curve"] if c["phase"] == "ppo"]
        rows.append({"variant": text, "minutes": minutes, **metrics,
                     "kl_to_ref_end": curve[-1].get("kl_to_ref") if curve else None,
                     "policy": policy.id})
        print(f"{text}: success {metrics['success_rate']:.3f}, return "
              f"{metrics['return_mean']:.2f}, length {metrics['length_mean']:.1f}, "
              f"KL end {rows[-1]['kl_to_ref_end']}, {minutes:.1f} min", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=2))
    print(f"\n{'variant':50s} success  return  length")
    for r in rows:
        print(f"{r['variant'][:50]:50s} {r['success_rate']:.3f}  {r['return_mean']:7.2f} "
              f"{r['length_mean']:6.1f}")


if __name__ == "__main__":
    main()
