"""Does play teach? (slow; not in CI) Free flights of the scripted play actor, relabelled into goal
demonstrations, then BC on them, evaluated on the cells of its own demos (paper §5.6, Table 4:
18 human flights of about 2.5 h gave 613 demos, and a policy of success 0.29 after iteration 1).

    python bench/play_bc.py --store play-bc-store --json bench/results/play_bc.json

Prints the flights' hours, the demos (count, length mean ± std, cells) and BC's deterministic
success and return on ``--eval-cells`` of the demos' cells (a seeded sample; all of them when
there are fewer). Resumable: the play, its relabel and the BC policy are found by name in
``--store``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from reproduce_attitude import play_demos  # bench/ is on sys.path when run as a script

import irpo_data
from irpo_data.base.errors import NotFound
from irpo_train.train import evaluate_policy, train_bc_on


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--store", required=True)
    parser.add_argument("--play-episodes", type=int, default=18)
    parser.add_argument("--play-seconds", type=float, default=500.0)
    parser.add_argument("--eval-cells", type=int, default=400)
    parser.add_argument("--bc-epochs", type=int, default=None, help="default: the card's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    store = irpo_data.init_store(args.store)
    play = play_demos(store, args)
    demos = store.get("play_demos")
    rows = demos.episodes().select(["goal_key", "length"]).to_pydict()
    cells = np.unique(rows["goal_key"])
    try:
        bc = store.policies.get("play_bc").id
    except NotFound:
        bc = train_bc_on(store, demos.id, "attitude", name="play_bc", seed=args.seed,
                         epochs=args.bc_epochs).id
    picked = cells if len(cells) <= args.eval_cells else np.sort(
        np.random.default_rng(args.seed).choice(cells, args.eval_cells, replace=False))
    goals = "keys:" + ",".join(str(int(k)) for k in picked)
    metrics = evaluate_policy(store, bc, goals=goals, seed=args.seed, workers=args.workers)
    lengths = np.array(rows["length"])
    out = {"play": play, "demo_length_mean": float(lengths.mean()),
           "demo_length_std": float(lengths.std()), "cells": int(len(cells)),
           "eval_cells": int(len(picked)), "bc": bc,
           "bc_success": metrics["success_rate"], "bc_return": metrics["return_mean"],
           "bc_length": metrics["length_mean"], "args": vars(args),
           "minutes": (time.perf_counter() - start) / 60}
    print(f"  demos {len(lengths)} ({lengths.mean():.1f} ± {lengths.std():.1f} steps) over "
          f"{len(cells)} cells; BC on {len(picked)} of them: success "
          f"{metrics['success_rate']:.3f}, return {metrics['return_mean']:.2f} "
          "(paper, human play: 613 demos, 0.29 after iteration 1)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
