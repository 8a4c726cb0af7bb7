"""KL-PPO's env steps per second on Reach: 8 envs on 2 processes against one env (slow-ish).

Both runs train the same BC-shaped policy (a fresh 256×256 tanh net with gSDE) with the same
KL-PPO settings but the number of envs and processes: rollouts of 256 steps per env, minibatch
256, 5 epochs, no warm-up, so each run spends its time as a real PPO run does (stepping, policy
forward passes, updates). Printed: steps per second of each layout and their ratio to one env,
measured in the same run.

    python bench/ppo_speed.py [--steps 16384] [--layouts 1x1 8x1 8x2]
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3.common.logger import configure

from irpo_train.kl_ppo import KLPPOConfig, make_kl_ppo
from irpo_train.policy_io import build_policy, new_spec
from irpo_train.vec_env import make_training_env


def steps_per_second(n_envs: int, processes: int, steps: int) -> float:
    env = make_training_env("reach", n_envs, processes, normalize_reward=True, gamma=0.98)
    th.manual_seed(0)
    init = build_policy(new_spec(env.observation_space, env.action_space, net_arch=[256, 256],
                                 use_sde=True))
    config = KLPPOConfig(total_timesteps=steps, value_warmup_steps=0, n_envs=n_envs,
                         env_processes=processes, n_steps=256, batch_size=256, n_epochs=5)
    model = make_kl_ppo(env, init, config)
    model.set_logger(configure(None, []))
    model.learn(256 * n_envs)  # start-up: processes, first reset, first update
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - started
    env.close()
    return steps / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16_384)
    parser.add_argument("--layouts", nargs="+", default=["1x1", "8x1", "8x2"],
                        help="ENVSxPROCESSES")
    args = parser.parse_args()
    rates = {}
    for layout in args.layouts:
        n_envs, processes = (int(x) for x in layout.split("x"))
        rates[layout] = steps_per_second(n_envs, processes, args.steps)
    base = rates.get("1x1") or next(iter(rates.values()))
    print(f"KL-PPO on Reach, {args.steps} env steps per layout (rollout 256 per env, "
          f"minibatch 256, 5 epochs)")
    for layout, rate in rates.items():
        n_envs, processes = layout.split("x")
        print(f"  {n_envs} env(s) on {processes} process(es): {rate:7.0f} steps/s   "
              f"{rate / base:.2f}x one env")


if __name__ == "__main__":
    main()
