"""What holds KL-PPO on Reach: controls from one π_1^0 and one preset (slow; not in CI).

Every control starts from the same BC policy π_1^0 (BC on the P controller's demos over the full
grid, the cycle's first iteration), trains on the full grid's goals with the same preset and
seed, and differs from ``kl`` (the preset as it is) in one setting:

    kl_copyV     the preset as trained before: V(s) copied from π_1^0's untrained value head
    lambda0_copyV  the same with λ = 0
    kl           the preset: λ 0.1 (per dimension, averaged), gSDE, value warm-up --warmup,
                 V(s) freshly initialised (every control below does the same)
    lambda0      λ = 0: plain PPO fine-tuning of π_1^0
    scratch      λ = 0 from untrained weights (BC for 0 epochs: only the observation normaliser)
    warmup_full  the preset's own value warm-up (1M env steps, actor frozen, log σ trained)
    ep100        training episodes truncated at 100 steps (evaluation and selection stay at 50)
    nosde        a state-independent σ (π_1^0 trained with use_sde = False as well)
    sigma        π's σ raised at the start to a median of --sigma (π_ref keeps BC's σ)
    lam001       λ = 0.01
    lam003       λ = 0.03

Each control scores its checkpoints every ``--select-every`` env steps on ``--select-goals``,
which records the learning curve (success, return, length, median σ, mean |μ|, KL to π_ref per
dimension, λ, entropy, explained variance) on the policy card, keeps the best checkpoint and
evaluates it deterministically on ``--eval-goals``. Resumable: a control whose JSON exists is
reported again; an interrupted one continues from its PPO checkpoint::

    python bench/reach_controls.py --store /tmp/controls --control kl --control lambda0 \\
        --out bench/results
    irpo-data plot curves ctl_kl_300k ctl_kl_copyV_300k --store /tmp/controls --out c.png
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from reproduce_reach import commit_of  # bench/ is on sys.path as a script

import irpo_data
from irpo_data.base.errors import IrpoError
from irpo_train.loop.train import (
    evaluate_policy,
    ppo_checkpoint_dir,
    ppo_config,
    train_bc_on,
    train_ppo_from,
)
from irpo_train.rollouts.rollout import ActorSpec, record

CONTROLS: dict[str, dict] = {
    "kl_copyV": {"value_init": "copy"},
    "lambda0_copyV": {"kl_coef": 0.0, "value_init": "copy"},
    "kl": {},
    "lambda0": {"kl_coef": 0.0},
    "scratch": {"kl_coef": 0.0, "init": "scratch"},
    "warmup_full": {"value_warmup_steps": 1_000_000},
    "ep100": {"train_max_episode_steps": 100},
    "nosde": {"use_sde": False, "init": "nosde"},
    "sigma": {"sigma": True},
    "lam001": {"kl_coef": 0.01},
    "lam003": {"kl_coef": 0.03},
}


def _policy(store, name: str, **train) -> str:
    try:
        return store.policies.get(name).id
    except IrpoError:
        return train_bc_on(store, _demos(store), "reach", name=name, **train).id


def _demos(store) -> str:
    try:
        return store.get("d0").id
    except IrpoError:
        spec = ActorSpec("demonstrator", "pid", "demonstrator:pid")
        version, _ = record(store, "reach", spec, "grid", seed=0, op="demos", name="d0")
        return version.id


def _inits(store, seed: int) -> dict[str, str]:
    return {"bc": _policy(store, "ctl_bc", seed=seed + 1),
            "scratch": _policy(store, "ctl_scratch", seed=seed + 1, epochs=0, untrained=True),
            "nosde": _policy(store, "ctl_bc_nosde", seed=seed + 1, use_sde=False)}


def _sigma_floor(store, policy: str, sigma: float) -> float:
    """The log σ floor that puts π's median σ on the demos' states at ``sigma``."""
    import torch as th

    from irpo_train.policy.policy_io import load_policy
    from irpo_train.policy.spaces import flatten_obs

    model = load_policy(store.policies.get(policy).folder)
    arrays = store.get("d0").to_numpy(["obs"])
    obs = flatten_obs({k[4:]: v for k, v in arrays.items() if k.startswith("obs")})
    states = th.as_tensor(obs[:: max(1, len(obs) // 4096)])
    with th.no_grad():
        scale = model.get_distribution(states).distribution.scale
    median = float(model.log_std.detach().median())
    return median + float(np.log(sigma / float(scale.median())))


def run_control(store, name: str, args, inits: dict[str, str]) -> dict:
    settings = dict(CONTROLS[name])
    init = inits[settings.pop("init", "bc")]
    if settings.pop("sigma", False):
        settings["log_std_floor"] = _sigma_floor(store, init, args.sigma)
    overrides = {"total_timesteps": args.ppo_steps, "value_warmup_steps": args.warmup,
                 "checkpoint_every": 50_000, "seed": args.seed} | settings
    select = {"select_every": args.select_every, "select_goals": args.select_goals}
    config = ppo_config("reach", args.preset, **overrides)
    folder = ppo_checkpoint_dir(store, init, "reach", config, train_goals="grid", **select)
    started = time.perf_counter()
    policy_name = f"ctl_{name}_{args.ppo_steps // 1000}k"
    try:  # trained before the evaluation was interrupted
        policy = store.policies.get(policy_name)
    except IrpoError:
        policy = train_ppo_from(store, init, "reach", name=policy_name, preset=args.preset,
                                train_goals="grid", resume=(folder / "state.json").is_file(),
                                notify=lambda m: print(f"  {name}: {m}", flush=True),
                                **select, **overrides)
    minutes = (time.perf_counter() - started) / 60
    metrics = evaluate_policy(store, policy.id, "reach", args.eval_goals)
    start = _start_metrics(store, init, args.eval_goals, Path(args.out))
    selection = policy.card.get("selection") or {}
    return {"control": name, "settings": {k: v for k, v in overrides.items()},
            "preset": config.preset, "init": init, "policy": policy.id, "minutes": minutes,
            "start": start, "final": metrics,
            "chosen_timesteps": selection.get("chosen_timesteps"),
            "curve": selection.get("curve"), "train_curve": policy.card.get("curve")}


def _start_metrics(store, policy: str, goals: str, out: Path) -> dict:
    """π^0's deterministic evaluation on ``goals``, evaluated once (kept beside the results)."""
    path = out / f"reach_control_start_{policy[:12]}_{goals.replace(':', '')}.json"
    if path.exists():
        return json.loads(path.read_text())
    metrics = evaluate_policy(store, policy, "reach", goals)
    path.write_text(json.dumps(metrics, indent=1))
    return metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--control", action="append", choices=sorted(CONTROLS), required=True,
                        help="a control to run, one setting off the preset (listed in this "
                        "script's docstring); repeat for more")
    parser.add_argument("--store", required=True,
                        help="the store folder (created if absent): D_0, the π_1^0 policies and "
                        "the PPO checkpoints, kept for resuming")
    parser.add_argument("--out", default="bench/results",
                        help="existing folder for the results, one JSON per control named by "
                        "it and --ppo-steps; one already there is reported again "
                        "(default: %(default)s)")
    parser.add_argument("--preset", default="authors",
                        help="the reach card's PPO preset every control starts from "
                        "(default: %(default)s)")
    parser.add_argument("--ppo-steps", type=int, default=300_000,
                        help="PPO env steps of each control (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=50_000,
                        help="value warm-up env steps; warmup_full uses 1,000,000 "
                        "(default: %(default)s)")
    parser.add_argument("--select-every", type=int, default=25_000,
                        help="score checkpoints every N PPO env steps on --select-goals and keep "
                        "the best; 0 keeps the last (default: %(default)s)")
    parser.add_argument("--select-goals", default="sample:64",
                        help="goals that score the checkpoints: sample:N, grid or keys:… of the "
                        "reach grid (default: %(default)s)")
    parser.add_argument("--eval-goals", default="grid",
                        help="goals of the deterministic evaluation of π^0 and π* (sample:N, "
                        "grid or keys:…; default: %(default)s)")
    parser.add_argument("--sigma", type=float, default=0.2,
                        help="the sigma control: π's median σ on the demos' states at the start "
                        "(default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="PPO's seed; the π_1^0 policies train with --seed + 1, D_0 with 0 "
                        "(default: %(default)s)")
    args = parser.parse_args()
    root = Path(args.store)
    store = irpo_data.open_store(root) if (root / "store.json").exists() \
        else irpo_data.init_store(root)
    inits = _inits(store, args.seed)
    for name in args.control:
        out = Path(args.out) / f"reach_control_{name}_{args.ppo_steps // 1000}k.json"
        if out.exists():
            result = json.loads(out.read_text())
        else:
            print(f"{name}: training", flush=True)
            result = run_control(store, name, args, inits) | {"args": vars(args),
                                                               "commit": commit_of()}
            out.write_text(json.dumps(result, indent=1))
        s, f = result["start"], result["final"]
        print(f"{name:12s} π^0 {s['success_rate']:.3f}/{s['return_mean']:7.2f}  →  "
              f"π* {f['success_rate']:.3f}/{f['return_mean']:7.2f} "
              f"(length {f['length_mean']:.2f}, chosen at {result['chosen_timesteps']}, "
              f"{result['minutes']:.0f} min)", flush=True)


if __name__ == "__main__":
    main()
