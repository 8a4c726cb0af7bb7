"""Reproduction on Reach (slow; not in CI): IRPO against BC and fixed-KL PPO at equal PPO steps.

IRPO runs ``--iterations`` of Algorithm 1 with ``--ppo-steps`` PPO steps each. The fixed-KL
baseline (λ 0.1, KL to π_1^0) trains once from the same π_1^0 for iterations × ppo-steps, so both
spend the same PPO environment steps (IRPO's extra rollouts for D'_k are not counted, as in the
paper). BC is π_1^0 itself. Both use the same PPO settings: Table 8, the learning rate decayed
linearly to 0 (the authors' code), a value warm-up of a tenth of the steps (their configs), and,
with ``--select-every``, the best checkpoint on 128 sampled goals (their EvalCallback). All
policies are evaluated deterministically on the same goals. Printed next to the paper's Table 1
row for Reach (returns: BC −42.68, fixed −10.39, IRPO −5.32; the demonstrator's D_E: 2621
trajectories of mean length 43.03 over the full grid).

    python bench/reproduce_reach.py [--goals grid] [--ppo-steps 50000] [--iterations 2]

The two arms can run as two processes (one core each), then be compared::

    python bench/reproduce_reach.py --part irpo  --json irpo.json  &
    python bench/reproduce_reach.py --part fixed --json fixed.json &
    wait; python bench/reproduce_reach.py --compare irpo.json fixed.json

The arms are the library's (:mod:`irpo_train.studies.sweep`; ``irpo-data sweep`` runs a grid of them
as Ray tasks): their runs are named by a key of the settings, so a ``--store`` given again with
the same settings finds the finished ones and resumes the others.

BC is deterministic, so the fixed arm's π_1^0, trained in its own store, is the IRPO arm's
(the printed policy ids show it). The README's runs (``--ppo-steps 500000 --ppo-lr 2e-5``, and
``--ppo-steps 1000000`` at Table 8's lr) are in ``bench/results/``; ``--compare`` reprints them.
``--log-std-floor`` and ``--seed`` reach both arms.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import irpo_data
from irpo_train.studies import sweep
from irpo_train.studies.sweep import RunPoint, SweepConfig

PAPER = {"bc": -42.68, "fixed": -10.39, "irpo": -5.32, "demos": 2621, "length": 43.03}
AUTHORS = {"reached": 3971, "length": 5.93}  # their iteration-3 policy (docs/reproductions.md)
TARGET = -25.0


def _point(args, arm: str) -> RunPoint:
    """The run of ``arm`` as the library's sweep runs it (:mod:`irpo_train.studies.sweep`): a grid
    of one seed and one λ (``args.task``, default reach; ``args.lambdas``, IRPO's λ_k per
    iteration, default --lam at each; ``args.start``, D_0 when it is not the demonstrator's)."""
    config = SweepConfig(task=getattr(args, "task", "reach"), seeds=[args.seed],
                         lambdas=[args.lam], arms=[arm], iterations=args.iterations,
                         goals=args.goals, ppo_steps=args.ppo_steps,
                         value_warmup_steps=args.value_warmup, preset=args.preset,
                         learning_rate=args.ppo_lr, envs=args.envs,
                         env_processes=args.env_processes, select_every=args.select_every,
                         select_goals=getattr(args, "select_goals", "sample:128"),
                         log_std_floor=args.log_std_floor,
                         bc_epochs=getattr(args, "bc_epochs", None),
                         start=getattr(args, "start", None),
                         fixed_train_goals=getattr(args, "fixed_train_goals", None),
                         irpo_lambdas=getattr(args, "lambdas", None),
                         ppo_start=getattr(args, "ppo_start", "restart"), workers=args.workers)
    return config.points()[0]


def add_ppo_start(parser: argparse.ArgumentParser) -> None:
    """``--ppo-start``: the library's :attr:`~irpo_train.studies.sweep.SweepConfig.ppo_start`,
    read by :func:`_point` (this bench's and the attitude bench's)."""
    parser.add_argument("--ppo-start", choices=("restart", "continue"), default="restart",
                        help="IRPO's PPO from iteration 2 on: a fresh V(s) (the paper) or V(s) "
                        "from the previous π* (default: %(default)s)")


BENCH_DIR = Path(__file__).resolve().parent


def commit_of(folder: Path = BENCH_DIR) -> str | None:
    """The git commit ``folder`` (default: bench/) is checked out at, ``+changes`` appended
    when a tracked file differs from it; None outside a git checkout (or without git)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
    try:
        head = git("rev-parse", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+changes" if changed else "")


def run_facts(started: float) -> dict:
    """What a results JSON records of its run beside the settings: ``minutes``, the wall time of
    this invocation since ``started`` (``time.perf_counter()``; a resumed run's earlier parts are
    not in it), and ``commit``, the code it ran (:func:`commit_of`)."""
    return {"minutes": (time.perf_counter() - started) / 60,
            "commit": commit_of()}


def _say(message: str) -> None:
    print(f"  {message}", flush=True)


def irpo_arm(store, args) -> dict:
    """Algorithm 1 as the cycle runs it (:func:`irpo_train.studies.sweep.irpo_arm`: the run of these
    settings, found by its tag and resumed, or started); the report's records per iteration."""
    return sweep.irpo_arm(store, _point(args, "irpo"), notify=_say)


def fixed_arm(store, args, bc: str | None = None) -> dict:
    """π_1^0 (BC on D_0, as the cycle trains it unless given), then one KL-PPO run of
    iterations × ppo-steps steps with λ fixed, evaluated like the cycle's policies
    (:func:`irpo_train.studies.sweep.fixed_arm`)."""
    return sweep.fixed_arm(store, _point(args, "fixed"), notify=_say, bc=bc)


ARM_KEYS = {"irpo": ("run", "bc", "records", "args"),
            "fixed": ("bc", "policy", "metrics", "chosen_timesteps", "args")}
"""What each arm's results hold (:func:`irpo_arm`, :func:`fixed_arm`, then ``args``)."""


def read_arm(parser: argparse.ArgumentParser, path: str, arm: str) -> dict:
    """One arm's results from a ``--json`` file: the arm itself (``"part": arm``, as this bench
    writes it) or ``{"irpo": …, "fixed": …}`` (the attitude bench's); a file that is neither,
    that holds no such arm, or whose arm lacks one of :data:`ARM_KEYS`, is refused in one
    line."""
    try:
        result = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        parser.error(f"--compare {path}: not a results file of this bench ({error})")
    if isinstance(result, dict) and result.get("part") != arm:
        result = result.get(arm)
    if not isinstance(result, dict) or result.get("part") != arm:
        parser.error(f"--compare {path}: holds no {arm} arm (run it with --part {arm})")
    missing = [key for key in ARM_KEYS[arm] if key not in result]
    if missing:
        parser.error(f"--compare {path}: its {arm} arm has no {', '.join(missing)} (damaged?)")
    return result


def compare(irpo: dict, fixed: dict, args) -> None:
    records = irpo["records"]
    print(f"\nReach, goals {args.goals}, {args.iterations} iterations x {args.ppo_steps} PPO "
          f"steps, preset {getattr(args, 'preset', None) or 'paper'} "
          f"(value warm-up {args.value_warmup}, lr {args.ppo_lr or '1e-4 (Table 8)'} "
          f"decayed linearly, λ {args.lam}, best checkpoint every {args.select_every} steps, "
          f"log σ floor {getattr(args, 'log_std_floor', None)}, PPO start "
          f"{getattr(args, 'ppo_start', 'restart')})")
    if irpo["bc"] != fixed["bc"]:
        print(f"warning: the arms' π_1^0 differ ({irpo['bc'][:12]} vs {fixed['bc'][:12]})")
    print("iter  demos  length  coverage   BC success/return   PPO success/return")
    for r in records:
        pol = ("" if r["iteration"] == 0 else
               f"   {r['bc_success']:.3f} / {r['bc_return']:7.2f}"
               f"     {r['ppo_success']:.3f} / {r['ppo_return']:7.2f}")
        print(f"{r['iteration']:4d}  {r['demos']:5d}  {r['demo_length_mean']:6.2f}  "
              f"{r['coverage']:.4f}{pol}")
    last, fm = records[-1], fixed["metrics"]
    print(f"BC (π_1^0):              success {records[1]['bc_success']:.3f}, return "
          f"{records[1]['bc_return']:.2f}   (paper {PAPER['bc']})")
    print(f"fixed KL, same PPO steps: success {fm['success_rate']:.3f}, return "
          f"{fm['return_mean']:.2f}   (paper {PAPER['fixed']}); "
          f"checkpoint at {fixed['chosen_timesteps']} steps")
    print(f"IRPO π_{args.iterations}*:               success {last['ppo_success']:.3f}, "
          f"return {last['ppo_return']:.2f}   (paper {PAPER['irpo']})")
    better = all(b["demo_length_mean"] <= a["demo_length_mean"] and
                 b["goals_covered"] >= a["goals_covered"]
                 for a, b in zip(records, records[1:], strict=False))
    print(f"D_k better than D_(k-1) at every k (no longer, no fewer cells): {better}")
    print(f"IRPO's policy at least as good as fixed KL (return): "
          f"{last['ppo_return'] >= fm['return_mean']}")
    print(f"both arms at return >= {TARGET} (the target): "
          f"{min(last['ppo_return'], fm['return_mean']) >= TARGET}")
    print(f"the authors' final Reach policy: {AUTHORS['reached']} of 4096 goals at mean length "
          f"{AUTHORS['length']}; IRPO here: {last['ppo_success'] * 4096:.0f} at "
          f"{last.get('ppo_length') or float('nan'):.2f}, fixed KL: "
          f"{fm['success_rate'] * 4096:.0f} at {fm['length_mean']:.2f} (on the goals above)")


def keep_policy(store, arm: dict, json_path: Path) -> Path:
    """Copy the arm's final π* (weights, policy.json and card, no pickle) beside its JSON, as
    ``<json stem>_policy/``: ``irpo-data eval --policy <that folder> --goals grid`` checks the
    figures without the training (every file is checked against the card first)."""
    ref = arm["records"][-1]["ppo_policy"] if arm["part"] == "irpo" else arm["policy"]
    target = json_path.with_name(json_path.stem + "_policy")
    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(store.policies.get(ref).folder, target)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", default="grid",
                        help="goals of the demonstrator, the rollouts and every evaluation "
                        "(sample:N, grid or keys:… of the reach grid; default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=50_000,
                        help="PPO env steps per IRPO iteration; the fixed-KL arm trains "
                        "iterations × this (default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=2,
                        help="IRPO iterations (default: %(default)s)")
    parser.add_argument("--lam", type=float, default=0.1,
                        help="λ of both arms: IRPO's at every iteration and the fixed-KL arm's "
                        "(default: %(default)s)")
    parser.add_argument("--ppo-lr", type=float, default=None, help="default: Table 8's 1e-4")
    parser.add_argument("--preset", default=None, help="the card's PPO preset (paper, "
                        "authors, tuned; default: the card's, tuned)")
    parser.add_argument("--value-warmup", type=int, default=None,
                        help="default: a tenth of --ppo-steps")
    parser.add_argument("--envs", type=int, default=None, help="default: the preset's")
    parser.add_argument("--env-processes", type=int, default=None,
                        help="default: the preset's")
    parser.add_argument("--select-every", type=int, default=25_000,
                        help="score checkpoints every N PPO steps; 0 keeps the last "
                        "(default: %(default)s)")
    parser.add_argument("--log-std-floor", type=float, default=None,
                        help="raise the median log σ of each PPO start to this (default: BC's σ)")
    parser.add_argument("--seed", type=int, default=0, help="the cycle's seed (both arms)")
    add_ppo_start(parser)
    parser.add_argument("--workers", type=int, default=2,
                        help="env processes for rollouts, evaluations and the IRPO arm's "
                        "checkpoint scores (default: %(default)s)")
    parser.add_argument("--part", choices=("both", "irpo", "fixed"), default="both",
                        help="the arms to run: both, IRPO only or fixed-KL only "
                        "(default: %(default)s)")
    parser.add_argument("--json", default=None, help="write this arm's results here")
    parser.add_argument("--compare", nargs=2, metavar=("IRPO_JSON", "FIXED_JSON"),
                        help="only print the comparison of two --json files, from --part irpo "
                        "and --part fixed")
    parser.add_argument("--store", default=None, help="keep the store here (else a temp dir)")
    args = parser.parse_args()
    if args.value_warmup is None:
        args.value_warmup = args.ppo_steps // 10
    if args.compare:
        irpo, fixed = (read_arm(parser, path, arm)
                       for path, arm in zip(args.compare, ("irpo", "fixed"), strict=True))
        compare(irpo, fixed, argparse.Namespace(**irpo["args"]))
        return
    root = Path(args.store) if args.store else Path(tempfile.mkdtemp(prefix="irpo-repro-"))
    started = time.perf_counter()
    try:
        store = (irpo_data.open_store(root) if (root / "store.json").is_file()
                 else irpo_data.init_store(root))
        irpo = irpo_arm(store, args) if args.part in ("both", "irpo") else None
        fixed = (fixed_arm(store, args, irpo["bc"] if irpo else None)
                 if args.part in ("both", "fixed") else None)
        facts = run_facts(started)
        print(f"\n{args.part}: {facts['minutes']:.1f} min on this machine")
        for arm in (irpo, fixed):
            if arm is not None:
                arm.update(args=vars(args), **facts)
        if args.json:
            Path(args.json).write_text(json.dumps(irpo or fixed, indent=2))
            keep_policy(store, irpo or fixed, Path(args.json))
        if irpo and fixed:
            compare(irpo, fixed, args)
    finally:
        if not args.store:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
