"""What the KL term of Eq. 7 costs: PPO throughput (env steps/s) with and without it.

Runs SB3's ``PPO`` and :class:`irpo_train.algos.kl_ppo.KLPPO` (λ = 0.1, fixed) in the same process,
alternating, from the same initial weights, with the reach hyperparameters of Table 8 and the
paper's 256×256 tanh MLP, on ``Pendulum-v1``, one torch thread. Prints each run and the median of
the per-pair ratios

    ratio = steps/s with KL / steps/s without      (anchor: the term must cost < 10%, ratio > 0.9)

Steps/s are counted per CPU second of this process (``time.process_time``), which other load on a
shared machine does not distort; wall-clock figures are printed beside them.

Usage: ``python bench/kl_cost.py [--steps 4096] [--repeats 5] [--env Pendulum-v1]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch as th
from stable_baselines3 import PPO

from irpo_train.algos.kl_ppo import KLPPO, ppo_kwargs, quiet_logger
from irpo_train.policy.policy_io import build_policy, new_spec, policy_kwargs, policy_spec
from irpo_train.task.ppo_config import KLPPOConfig

ANCHOR = 0.9


def steps_per_second(model: PPO, steps: int) -> tuple[float, float]:
    """(env steps per CPU second of this process, env steps per wall second)."""
    model.set_logger(quiet_logger())
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(steps)
    return steps / (time.process_time() - cpu), steps / (time.perf_counter() - wall)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1",
                        help="Gymnasium env id both PPOs train on (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=4096,
                        help="env steps per run (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=5,
                        help="runs of each, alternating (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (default: %(default)s)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    config = KLPPOConfig(kl_coef=0.1, value_warmup_steps=0)
    env = gym.make(args.env)
    th.manual_seed(0)
    init = build_policy(
        new_spec(env.observation_space, env.action_space, net_arch=[256, 256], use_sde=True)
    )
    kwargs = ppo_kwargs(config)

    def without_kl() -> PPO:
        model = PPO("MlpPolicy", env, policy_kwargs=policy_kwargs(policy_spec(init)), **kwargs)
        model.policy.load_state_dict(init.state_dict())
        return model

    def with_kl() -> PPO:
        return KLPPO("MlpPolicy", env, init_policy=init, kl_coef=config.kl_coef, **kwargs)

    steps_per_second(with_kl(), 2 * config.n_steps)  # warm caches and lazy imports
    runs: dict[str, list[tuple[float, float]]] = {"without KL": [], "with KL": []}
    for i in range(args.repeats):
        for name, make in (("without KL", without_kl), ("with KL", with_kl)):
            cpu_sps, wall_sps = steps_per_second(make(), args.steps)
            runs[name].append((cpu_sps, wall_sps))
            print(
                f"run {i + 1}  {name:<11} {cpu_sps:6.0f} steps/CPU-s {wall_sps:6.0f} steps/wall-s"
            )

    def median_ratio(k: int) -> float:
        pairs = zip(runs["with KL"], runs["without KL"], strict=True)
        return statistics.median(w[k] / wo[k] for w, wo in pairs)

    ratio, wall_ratio = median_ratio(0), median_ratio(1)
    print(
        f"{args.env}, {args.steps} steps x {args.repeats}, n_steps={config.n_steps}, "
        f"batch={config.batch_size}, epochs={config.n_epochs}, net 256x256, use_sde=True"
    )
    for name, values in runs.items():
        print(f"median {name:<11} {statistics.median(v[0] for v in values):6.0f} steps/CPU-s")
    print(f"wall-clock ratio {wall_ratio:.3f} (noisy where the machine is shared)")
    verdict = "ok" if ratio > ANCHOR else "ABOVE the 10% budget"
    print(
        f"ratio with/without KL = {ratio:.3f} (cost {100 * (1 - ratio):.1f}%; "
        f"anchor > {ANCHOR}: {verdict})"
    )


if __name__ == "__main__":
    main()
