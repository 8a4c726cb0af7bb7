"""Reproduction on attitude, the paper's main task (slow; not in CI): Table 3's columns per IRPO
iteration, and fixed-KL PPO at equal PPO steps.

D_0 is the PID over ``--goals`` (a seeded sample of the 50,715-cell grid; the full grid takes
about 10M env steps, more than this 2-core machine does in the time below). IRPO runs
``--iterations`` of Algorithm 1 with the paper's λ schedule (``--lambdas``, Fig. 4d: 1e-3 first,
then 1e-1) and ``--ppo-steps`` PPO steps each, the card's BC (Table 7) and PPO (Table 8) settings
otherwise. The fixed-KL arm trains once from the same π_1^0, λ ``--lam``, for iterations ×
ppo-steps. Both arms train on the run's cells and keep their best checkpoint, scored every
``--select-every`` steps on ``--select-cells`` of those cells, π^0 the first candidate. Per
iteration it prints D_k's quantity, length and smoothness (mean ± std), coverage and difficulty
histogram, and π_k^0's and π_k*'s success and return, beside the paper's Table 3
and Table 4 rows (PID: 10,184 demos of 281.83 ± 149.48 steps, π success 0.38; after one
iteration with f = −length: 24,924 demos of 124.64 ± 53.07 steps, π success 0.54).

    python bench/reproduce_attitude.py --store attitude-store --json bench/results/attitude.json

``--demos play`` is Table 4's run on play data: D_0 is ``--play-episodes`` free flights of
``--play-seconds`` each by the scripted play actor (the PID through random commands with stick
noise, a stand-in for the paper's 18 human flights of about 2.5 h), relabelled into goal
demonstrations (``irpo-data relabel``); the cycle then runs as above (the IRPO arm only). Its
Table 4 columns print next to the paper's and, with ``--pid-json``, next to the same run from
PID demonstrations::

    python bench/reproduce_attitude.py --store play-store --demos play --part irpo \
        --json bench/results/attitude_play.json --pid-json bench/results/attitude.json

Resumable: run it again with the same ``--store`` after a stop and it continues (inside PPO
steps too). The arms can run as two processes, one core each (``--part irpo`` / ``--part fixed``
with ``--json``, then ``--compare``), as in ``bench/reproduce_reach.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from reproduce_reach import (  # bench/ is on sys.path as a script
    add_ppo_start,
    fixed_arm,
    irpo_arm,
    read_arm,
    run_facts,
)

import irpo_data
from irpo_data.base.errors import IrpoError, PolicyNotFound
from irpo_train.task.task import Task

TABLE4 = {"play": {1: (613, "143.71±23.91", "0.29±0.02"), 2: (21014, "133.96±51.57", "0.36±0.03")},
          "pid": {1: (10184, "281.83±149.48", "0.38±0.02"), 2: (24924, "124.64±53.07",
                                                                "0.54±0.01")}}
PAPER = {1: {"demos": 10184, "length": "281.83±149.48", "smooth": "2.11±2.21", "success": 0.38},
         2: {"demos": 24924, "length": "124.64±53.07", "smooth": "7.42±6.38", "success": 0.54}}


def compare(irpo: dict, fixed: dict | None, args) -> None:
    print(f"\nattitude, goals {args.goals}, {args.iterations} iterations x {args.ppo_steps} PPO "
          f"steps, λ {args.lambdas}, fixed-KL λ {args.lam}, PPO start "
          f"{getattr(args, 'ppo_start', 'restart')}")
    print("iter  demos  length (mean±std)  smooth (mean±std)  coverage  BC success/return  "
          "PPO success/return   paper (demos, length, smooth, success)")
    for r in irpo["records"]:
        k = r["iteration"]
        pol = ("" if k == 0 else f"  {r['bc_success']:.3f}/{r['bc_return']:8.1f}  "
               f"{r['ppo_success']:.3f}/{r['ppo_return']:8.1f}")
        paper = PAPER.get(k + 1, {})
        print(f"{k:4d}  {r['demos']:5d}  {r['demo_length_mean']:7.2f}±{r['demo_length_std']:<7.2f}"
              f"  {r['smoothness_mean']:7.4f}±{r['smoothness_std']:<7.4f}  "
              f"{r['coverage']:.5f}{pol}   {paper}")
        if r.get("difficulty_counts"):
            print(f"      difficulty histogram of D_{k}: {r['difficulty_counts']}")
    if fixed is not None:
        m = fixed["metrics"]
        print(f"fixed KL, same PPO steps: success {m['success_rate']:.3f}, return "
              f"{m['return_mean']:.1f}")


def plot_arms(irpo: dict, fixed: dict | None, irpo_store, fixed_store, out: str) -> Path:
    """Success, return, σ and the KL at every scored checkpoint, on one axis of env steps: IRPO's
    π_k* curves end to end (iteration k starts where k − 1's budget ended), fixed KL's beside."""
    from irpo_data.views.plots import plot_curves, selection_curve
    from irpo_train.loop.cycle import load_run

    curves: dict[str, tuple[list[dict], int | None]] = {}
    offset = 0
    steps = [s for s in load_run(irpo_store, irpo["run"])["steps"] if s["kind"] == "ppo"]
    for step in sorted(steps, key=lambda s: s["iteration"]):
        card = irpo_store.policies.get(step["output"]).card
        label = f"IRPO π_{step['iteration']}*"
        points, chosen = selection_curve(label, card)
        curves[label] = ([{**p, "timesteps": p["timesteps"] + offset} for p in points],
                         None if chosen is None else chosen + offset)
        offset += int(card["metrics"]["timesteps"])
    if fixed is not None:
        curves["fixed KL"] = selection_curve(
            "fixed KL", fixed_store.policies.get(fixed["policy"]).card)
    panels = (("success_rate", "success rate"), ("return_mean", "mean return"),
              ("sigma_median", "median σ of π"), ("kl_to_ref", "KL(π_ref ‖ π) per dimension"))
    return plot_curves(curves, out, panels=panels, columns=2)


def play_demos(store, args) -> dict:
    """D_0 from play: record the free flights (version ``play``) and relabel them
    (``play_demos``); a resumed run finds both by name."""
    from irpo_train.rollouts.rollout import record_play

    try:
        flights = store.get("play")
    except irpo_data.base.errors.NotFound:
        flights, _ = record_play(store, "attitude", args.play_episodes, args.play_seconds,
                                 seed=args.seed, workers=args.workers, name="play")
    try:
        demos = store.get("play_demos")
    except irpo_data.base.errors.NotFound:
        demos, _ = store.relabel(flights, name="play_demos")
    params = demos.manifest["op"]["params"]
    print(f"  play: {len(flights)} flights, {params['play_hours']:.2f} h -> {len(demos)} demos "
          f"({params['demos_per_hour']:.0f} per hour of play)", flush=True)
    return {"flights": len(flights), "play_hours": params["play_hours"],
            "play_steps": params["play_steps"], "starts": params["starts"],
            "segments": params["segments"], "demos": len(demos),
            "demos_per_hour": params["demos_per_hour"], "version": demos.id}


def table4(play: dict | None, pid: dict | None) -> None:
    """Table 4's columns per iteration: demos, length, policy success; play, then PID."""
    print("\nTable 4 (demos in iteration k are D_{k-1}; success is π_k*'s)")
    print("source  iter  demos  length (mean±std)  BC success  PPO success   paper (demos, "
          "length, success)")
    for source, arm in (("play", play), ("pid", pid)):
        if arm is None:
            continue
        recs = {r["iteration"]: r for r in arm["records"]}
        for k in sorted(x for x in recs if x >= 1):
            d, r = recs[k - 1], recs[k]
            print(f"{source:6s}  {k:4d}  {d['demos']:5d}  {d['demo_length_mean']:7.2f}±"
                  f"{d['demo_length_std']:<7.2f}    {r['bc_success']:.3f}      "
                  f"{r['ppo_success']:.3f}      {TABLE4[source].get(k, '')}")


def _select_keys(args) -> str:
    """``--select-cells`` of the run's cells (a seeded sample), as ``keys:…``: the goals both
    arms score their checkpoints on."""
    import numpy as np

    from irpo_train.task.task import keys_goals

    keys = Task.of("attitude").goal_keys(args.goals, args.seed)
    if len(keys) > args.select_cells:
        keys = np.sort(np.random.default_rng(args.seed).choice(keys, args.select_cells,
                                                               replace=False))
    return keys_goals(keys)


def _lambdas(parser: argparse.ArgumentParser, given: str | None, iterations: int) -> list[float]:
    """λ_k per iteration: the paper's schedule (Fig. 4d) for any number of iterations, or the
    given list, which must name one λ or one per iteration."""
    if given is None:
        return [1e-3] + [1e-1] * (iterations - 1)
    try:
        lambdas = [float(x) for x in given.split(",")]
    except ValueError:
        parser.error(f"--lambdas: not a comma-separated list of numbers: {given!r}")
    if len(lambdas) not in (1, iterations):
        parser.error(f"--lambdas: give one λ or one per iteration ({iterations}), "
                     f"got {len(lambdas)}")
    return lambdas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", default="sample:1000",
                        help="the run's cells: D_0, training, rollouts and evaluations (sample:N, "
                        "grid or keys:… of the attitude grid; default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=100_000,
                        help="PPO env steps per IRPO iteration; the fixed-KL arm trains "
                        "iterations × this (default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=2,
                        help="IRPO iterations (default: %(default)s)")
    parser.add_argument("--lambdas", default=None,
                        help="λ_k per iteration, comma-separated (default: the paper's "
                        "schedule, 1e-3 at the first iteration and 1e-1 after)")
    parser.add_argument("--lam", type=float, default=1e-3, help="the fixed-KL arm's λ "
                        "(default: %(default)s)")
    parser.add_argument("--ppo-lr", type=float, default=None,
                        help="PPO learning rate (default: the preset's)")
    parser.add_argument("--preset", default=None,
                        help="the attitude card's PPO preset (paper, tuned, authors; default: the "
                        "card's)")
    parser.add_argument("--value-warmup", type=int, default=None,
                        help="default: a tenth of --ppo-steps")
    parser.add_argument("--bc-epochs", type=int, default=None, help="default: Table 7's 300")
    parser.add_argument("--select-every", type=int, default=25_000,
                        help="score checkpoints every N PPO env steps on --select-cells and keep "
                        "the best; 0 keeps the last (default: %(default)s)")
    parser.add_argument("--select-cells", type=int, default=64,
                        help="how many of the run's cells score the checkpoints "
                        "(default: %(default)s)")
    parser.add_argument("--workers", type=int, default=1,
                        help="env processes for rollouts, evaluations and the IRPO arm's "
                        "checkpoint scores (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the cycle's seed, both arms: goal samples, episodes, trainers "
                        "(default: %(default)s)")
    add_ppo_start(parser)
    parser.add_argument("--part", choices=("both", "irpo", "fixed"), default="both",
                        help="the arms to run: both, IRPO only or fixed-KL only "
                        "(default: %(default)s)")
    parser.add_argument("--json", default=None,
                        help="write both arms' results here, as {\"irpo\": …, \"fixed\": …} "
                        "(an arm not run is null)")
    parser.add_argument("--bc", default=None, help="with --part fixed: π_1^0 (a policy id in "
                        "--store, as the IRPO arm's run trained it), else trained anew")
    parser.add_argument("--compare", nargs=2, metavar=("IRPO_JSON", "FIXED_JSON"),
                        help="only print the tables of two --json files, from --part irpo and "
                        "--part fixed")
    parser.add_argument("--store", required=True, help="the store (kept, for resuming)")
    parser.add_argument("--plot", default=None, metavar="PNG",
                        help="with --compare: draw both arms' checkpoint scores on one axis of "
                        "env steps (IRPO's iterations end to end) into this file")
    parser.add_argument("--fixed-store", default=None,
                        help="with --compare --plot: the store the fixed-KL arm ran in "
                        "(default: --store, where --part both runs both)")
    parser.add_argument("--demos", choices=("pid", "play"), default="pid",
                        help="D_0: the PID over --goals, or relabelled play (Table 4; "
                        "default: %(default)s)")
    parser.add_argument("--play-episodes", type=int, default=18,
                        help="with --demos play: free flights of the scripted play actor "
                        "(default: %(default)s)")
    parser.add_argument("--play-seconds", type=float, default=500.0,
                        help="with --demos play: simulated seconds of each flight, fewer where "
                        "it crashes (default: %(default)s)")
    parser.add_argument("--pid-json", default=None,
                        help="with --demos play: the PID run at the same settings, for Table 4")
    args = parser.parse_args()
    if (args.plot or args.fixed_store) and not args.compare:
        parser.error("--plot and --fixed-store go with --compare")
    if args.fixed_store and not args.plot:
        parser.error("--fixed-store names where --plot finds the fixed-KL arm; give --plot")
    args.task = "attitude"
    args.lambdas = _lambdas(parser, args.lambdas, args.iterations)
    if args.value_warmup is None:
        args.value_warmup = args.ppo_steps // 10
    args.envs = args.env_processes = args.log_std_floor = None
    if args.compare:
        irpo, fixed = (read_arm(parser, path, arm)
                       for path, arm in zip(args.compare, ("irpo", "fixed"), strict=True))
        compare(irpo, fixed, argparse.Namespace(**irpo["args"]))
        table4(None, irpo)
        if args.plot:
            try:
                store = irpo_data.open_store(args.store)
                other = irpo_data.open_store(args.fixed_store) if args.fixed_store else store
                print(f"wrote {plot_arms(irpo, fixed, store, other, args.plot)}")
            except IrpoError as error:
                hint = ("" if args.fixed_store or not isinstance(error, PolicyNotFound)
                        else " (the fixed-KL arm's store: --fixed-store)")
                parser.exit(1, f"reproduce_attitude.py: error: {error}{hint}\n")
        return
    # both arms train on the run's cells and keep the best checkpoint on --select-cells of them
    # (named by key: sample:N given to PPO would be drawn again with PPO's seed, other cells)
    args.select_goals = _select_keys(args)
    args.fixed_train_goals = Task.of("attitude").pinned_goals(args.goals, args.seed)
    root = Path(args.store)
    store = (irpo_data.open_store(root) if (root / "store.json").is_file()
             else irpo_data.init_store(root))
    started = time.perf_counter()
    played = None
    if args.demos == "play":
        played = play_demos(store, args)
        args.start = played["version"]
    irpo = irpo_arm(store, args) if args.part in ("both", "irpo") else None
    if irpo is not None and played is not None:
        irpo["play"] = played
    fixed = (fixed_arm(store, args, irpo["bc"] if irpo else args.bc)
             if args.part in ("both", "fixed") else None)
    facts = run_facts(started)
    for arm in (irpo, fixed):
        if arm is not None:
            arm.update(args=vars(args), **facts)
    if args.json:
        Path(args.json).write_text(json.dumps({"irpo": irpo, "fixed": fixed}, indent=2))
    if irpo:
        compare(irpo, fixed, args)
        pid = json.loads(Path(args.pid_json).read_text())["irpo"] if args.pid_json else None
        if played is None:
            table4(None, irpo)
        else:
            table4(irpo, pid)
    print(f"\n{args.part}: {facts['minutes']:.1f} min on this machine")


if __name__ == "__main__":
    main()
