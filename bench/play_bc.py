"""Does play teach? (slow; not in CI) Free flights of the scripted play actor, relabelled into goal
demonstrations, then BC on them, evaluated on the cells of its own demos (paper §5.6, Table 4:
18 human flights of about 2.5 h gave 613 demos, and a policy of success 0.29 after iteration 1).

    python bench/play_bc.py --store play-bc-store --json bench/results/play_bc.json

Prints the flights' hours, the demos (count, length mean ± std, cells) and BC's deterministic
success and return on ``--eval-cells`` of the demos' cells (a seeded sample; all of them when
there are fewer). Resumable: the play, its relabel and the BC policy are found by name in
``--store``.

``--hold-steps N`` relabels the same play with the card's ``[relabel] hold_steps`` set to N (a
start then demonstrates only the cells of its first hold of N steps), into ``play_demos_holdN``
and ``play_bc_holdN`` (``play_bc_holdN_eE`` with ``--bc-epochs E``), through a copy of the
card folder (``IRPO_TASKS``) that differs from the package's in that one value.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from reproduce_attitude import play_demos  # bench/ is on sys.path when run as a script

import irpo_data
from irpo_data.base.errors import NotFound
from irpo_train.loop.train import evaluate_policy, train_bc_on
from irpo_train.task.task import keys_goals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--store", required=True,
                        help="the store folder (created if absent); a rerun finds the play, its "
                        "relabel and the BC policy there by name")
    parser.add_argument("--play-episodes", type=int, default=18,
                        help="free flights of the scripted play actor (default: %(default)s)")
    parser.add_argument("--play-seconds", type=float, default=500.0,
                        help="simulated seconds of each flight, fewer where it crashes "
                        "(default: %(default)s)")
    parser.add_argument("--eval-cells", type=int, default=400,
                        help="demo cells BC is evaluated on, a seeded sample; all of them when "
                        "there are fewer (default: %(default)s)")
    parser.add_argument("--bc-epochs", type=int, default=None, help="default: the card's")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the flights, BC, the evaluation cells' sample and the "
                        "evaluation (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes for the flights and the evaluation (default: %(default)s)")
    parser.add_argument("--hold-steps", type=int, default=None,
                        help="relabel with this [relabel] hold_steps (default: the card's)")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    args = parser.parse_args()
    start = time.perf_counter()
    store = irpo_data.init_store(args.store)
    play = play_demos(store, args)
    demos = store.get("play_demos")
    suffix = ""
    if args.hold_steps is not None:
        suffix = f"_hold{args.hold_steps}"
        demos = _relabel_with_holds(store, args.hold_steps, f"play_demos{suffix}")
        params = demos.manifest["op"]["params"]
        play = {**play, "demos": len(demos), "version": demos.id, "segments": params["segments"],
                "demos_per_hour": len(demos) / params["play_hours"],
                "hold_steps": args.hold_steps}
    if args.bc_epochs is not None:  # another BC of the same demos
        suffix += f"_e{args.bc_epochs}"
    rows = demos.episodes().select(["goal_key", "length"]).to_pydict()
    cells = np.unique(rows["goal_key"])
    try:
        bc = store.policies.get(f"play_bc{suffix}").id
    except NotFound:
        bc = train_bc_on(store, demos.id, "attitude", name=f"play_bc{suffix}", seed=args.seed,
                         epochs=args.bc_epochs).id
    picked = cells if len(cells) <= args.eval_cells else np.sort(
        np.random.default_rng(args.seed).choice(cells, args.eval_cells, replace=False))
    goals = keys_goals(picked)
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


def _relabel_with_holds(store, hold_steps: int, name: str):
    """The play relabelled with ``hold_steps`` (found by name when done already)."""
    import os
    import re
    import shutil
    import tempfile
    from pathlib import Path

    from irpo_data.task.card import cards_dir

    try:
        return store.get(name)
    except NotFound:
        pass
    folder = Path(tempfile.mkdtemp(prefix="irpo-cards-"))
    for card in cards_dir().glob("*.toml"):
        shutil.copy(card, folder / card.name)
    text = (folder / "attitude.toml").read_text()
    changed = re.sub(r"^hold_steps = \d+", f"hold_steps = {hold_steps}", text, count=1,
                     flags=re.M)
    assert changed != text or f"hold_steps = {hold_steps}" in text, "no hold_steps in the card"
    (folder / "attitude.toml").write_text(changed)
    os.environ["IRPO_TASKS"] = str(folder)
    demos, _ = store.relabel(store.get("play"), task="attitude", name=name)
    recorded = demos.manifest["op"]["params"]["relabel_rule"]["hold_steps"]
    assert recorded == hold_steps, f"the relabel recorded hold_steps {recorded}"
    return demos


if __name__ == "__main__":
    main()
