"""BC on one's own demos of an env no card covers (slow; not in CI): does it clone them?

A user's data, as a Minari user makes it: a seeded noisy heuristic drives the env for
``--episodes`` episodes, ``minari.create_dataset_from_buffers`` writes them as a local Minari
dataset, ``import_minari`` imports it (the task card derived from its env spec: one cell, f the
return) and ``train_bc_on`` clones it with the defaults of a card without a ``[bc]`` table
(:data:`irpo_train.task.bc_config.UNTUNED_DEFAULTS`). The policy is then evaluated deterministically
on ``--eval-episodes`` episodes, and so is a uniformly random policy on the same episode seeds.
The figure is BC's return normalised between the two:

    score = (R_bc - R_random) / (R_demos - R_random)

1 is the demos' mean return, 0 a random policy's. With ``--before`` the same demos are also
cloned with the settings a derived card had before (gSDE, 10 epochs, no early stopping).

    python bench/own_data_bc.py                      # the three envs below, and the settings before
    python bench/own_data_bc.py --envs Pendulum-v1 --no-before

The heuristics: Pendulum-v1, an energy-shaping swing-up then a PD balance (torque noise σ 0.3);
MountainCarContinuous-v0, push the way the car moves (σ 0.3); Reacher-v5 (MuJoCo), a
Jacobian-transpose P controller with joint damping (σ 0.1).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

Heuristic = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def pendulum(obs: np.ndarray, rng: np.random.Generator, noise: float = 0.3) -> np.ndarray:
    """Swing up by pumping energy towards the upright's (E = θ̇²/6 + 5 cos θ, 5 at the top),
    then balance with PD once cos θ > 0.85; torque noise σ ``noise``."""
    cos, sin, speed = obs
    if cos > 0.85:
        torque = -(10.0 * np.arctan2(sin, cos) + 2.0 * speed)
    else:
        pump = (5.0 - (speed * speed / 6 + 5.0 * cos)) * speed
        torque = 2.0 * np.sign(pump) if abs(pump) > 0.1 else 2.0
    return np.clip([torque + noise * rng.normal()], -2, 2).astype(np.float32)


def mountain_car(obs: np.ndarray, rng: np.random.Generator, noise: float = 0.3) -> np.ndarray:
    """Push the way the car moves (forward from rest), so each swing gains energy."""
    push = 1.0 if obs[1] >= 0 else -1.0
    return np.clip([push + noise * rng.normal()], -1, 1).astype(np.float32)


def reacher(obs: np.ndarray, rng: np.random.Generator, noise: float = 0.1) -> np.ndarray:
    """Torques J^T · 50 (target - fingertip) - 0.2 q̇, the arm's links 0.1 and 0.11 long."""
    c1, c2, s1, s2 = obs[:4]
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    jacobian = np.array([[-0.1 * s1 - 0.11 * s12, -0.11 * s12],
                         [0.1 * c1 + 0.11 * c12, 0.11 * c12]])
    torque = 50.0 * jacobian.T @ -obs[8:10] - 0.2 * obs[6:8] + noise * rng.normal(size=2)
    return np.clip(torque, -1, 1).astype(np.float32)


HEURISTICS: dict[str, Heuristic] = {"Pendulum-v1": pendulum,
                                    "MountainCarContinuous-v0": mountain_car,
                                    "Reacher-v5": reacher}


def record_demos(env_id: str, episodes: int, seed: int):
    """``episodes`` of the env's heuristic (episode i reset with seed ``seed + i``) as Minari's
    episode buffers, and their returns."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    env, act = gym.make(env_id), HEURISTICS[env_id]
    rng = np.random.default_rng(seed)
    buffers, returns = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        steps = {"observations": [obs], "actions": [], "rewards": [], "terminations": [],
                 "truncations": []}
        while True:
            action = act(obs, rng)
            obs, reward, terminated, truncated, _ = env.step(action)
            for key, value in (("observations", obs), ("actions", action), ("rewards", reward),
                               ("terminations", terminated), ("truncations", truncated)):
                steps[key].append(value)
            if terminated or truncated:
                break
        buffers.append(EpisodeBuffer(**{k: np.asarray(v) for k, v in steps.items()}))
        returns.append(float(np.sum(steps["rewards"])))
    return env, buffers, returns


def random_returns(env_id: str, episodes: int, seed: int) -> list[float]:
    """A uniformly random policy's returns, episode k reset with seed ``seed + k`` (as the
    evaluation's)."""
    env, returns = gym.make(env_id), []
    for k in range(episodes):
        env.reset(seed=seed + k)
        env.action_space.seed(seed + k)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def clone(store, version: str, eval_episodes: int, eval_seed: int, **settings) -> dict:
    """BC on ``version`` with ``settings`` over the card's, evaluated deterministically."""
    from irpo_train.loop.train import evaluate_policy, train_bc_on

    started = time.perf_counter()
    policy = train_bc_on(store, version, **settings)
    seconds = time.perf_counter() - started
    metrics = evaluate_policy(store, policy.id, goals=f"sample:{eval_episodes}", seed=eval_seed)
    m = policy.card["metrics"]
    return {"return": metrics["return_mean"], "std": metrics["return_std"],
            "best_epoch": m["best_epoch"], "epochs_run": m.get("epochs_run", m["best_epoch"]),
            "use_sde": policy.card["hyperparameters"]["use_sde"], "seconds": seconds}


def bench_env(env_id: str, args: argparse.Namespace, root: Path) -> list[dict]:
    """The demos of ``env_id`` made, imported and cloned: one row per BC setting."""
    import minari

    import irpo_data
    from irpo_data.interop.minari import import_minari

    env, buffers, demo_returns = record_demos(env_id, args.episodes, args.seed)
    dataset_id = f"own/{env_id.lower().replace('_', '-')}-heuristic-v0"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env, algorithm_name="noisy heuristic",
            author="bench", author_email="bench@example.org",
            code_permalink="https://example.org/own_data_bc", description="bench/own_data_bc.py")
    store = irpo_data.init_store(root / f"store-{env_id}")
    version = import_minari(store, dataset_id)
    random = float(np.mean(random_returns(env_id, args.eval_episodes, args.eval_seed)))
    demos = float(np.mean(demo_returns))
    arms = [("defaults", {"epochs": args.epochs})]
    if args.before:
        arms.append(("before", {"use_sde": True, "epochs": 10, "patience": 0}))
    rows = []
    for label, settings in arms:
        got = clone(store, version.id, args.eval_episodes, args.eval_seed, seed=args.seed,
                    **settings)
        rows.append({"env": env_id, "task": version.task, "settings": label, "demos": demos,
                     "random": random, **got,
                     "score": (got["return"] - random) / (demos - random)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", default=",".join(HEURISTICS),
                        help="comma-separated env ids, of: " + ", ".join(HEURISTICS)
                        + " (default: all)")
    parser.add_argument("--episodes", type=int, default=50,
                        help="demo episodes of the heuristic (default: %(default)s)")
    parser.add_argument("--eval-episodes", type=int, default=20,
                        help="deterministic evaluation episodes of each policy, and of the "
                        "random one (default: %(default)s)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="BC's epochs (default: the derived card's, early stopping on)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seeds the demos (episode i: seed + i) and BC (default: %(default)s)")
    parser.add_argument("--eval-seed", type=int, default=10_000,
                        help="episode k of the evaluations is reset with eval-seed + k "
                        "(default: %(default)s, away from the demos' seeds)")
    parser.add_argument("--before", action=argparse.BooleanOptionalAction, default=True,
                        help="also clone with a derived card's settings before (gSDE, 10 "
                        "epochs) (default: on)")
    args = parser.parse_args()
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = [e for e in envs if e not in HEURISTICS]
    if unknown or not envs or args.episodes < 2 or args.eval_episodes < 1:
        parser.error(f"--envs takes {', '.join(HEURISTICS)}; --episodes >= 2, "
                     "--eval-episodes >= 1")
    with tempfile.TemporaryDirectory(prefix="own-data-bc-") as tmp:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(tmp) / "minari")
        rows = [row for env_id in envs for row in bench_env(env_id, args, Path(tmp))]
    print(f"BC on {args.episodes} demos of a noisy heuristic per env; {args.eval_episodes} "
          "deterministic evaluation episodes")
    print(f"{'env':26} {'settings':9} {'demos':>9} {'random':>9} {'BC return':>16} "
          f"{'score':>6}  epoch kept/run  gSDE  seconds")
    for r in rows:
        print(f"{r['env']:26} {r['settings']:9} {r['demos']:9.1f} {r['random']:9.1f} "
              f"{r['return']:9.1f} ±{r['std']:5.1f} {r['score']:6.2f}  "
              f"{r['best_epoch']:5}/{r['epochs_run']:<8} {'yes' if r['use_sde'] else 'no':5} "
              f"{r['seconds']:7.0f}")
    for r in rows:
        if r["settings"] == "defaults":
            print(f"score {r['env']}: {r['score']:.3f}")


if __name__ == "__main__":
    main()
