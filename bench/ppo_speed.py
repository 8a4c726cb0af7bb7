"""KL-PPO's env steps per second on Reach: 8 envs on 2 processes against one env (slow-ish).

Both runs train the same BC-shaped policy (a fresh 256×256 tanh net with gSDE) with the same
KL-PPO settings but the number of envs and processes: rollouts of 256 steps per env, minibatch
256, 5 epochs, no warm-up, so each run spends its time as a real PPO run does (stepping, policy
forward passes, updates). Printed: steps per second of each layout and their ratio to one env,
measured in the same run, and against the bare envs: ``--bare P`` processes side by side,
each stepping its share of the envs with random actions and nothing else (no policy, no buffer,
no pipes), the most that P cores step Reach. The target: training at ≥ 0.8× the bare rate of as
many processes. ``--stepping`` adds the training layout's envs stepped alone (the same processes,
wrappers and pipes, random actions, no policy and no update): the most that synchronous
stepping gets, whatever the policy and the update cost. Each layout's line also gives where its
time went: in the envs' ``step`` (the worker processes' stepping and the pipes), in PPO's update
(``train``), and the rest (the policy's forward passes and the rollout buffer).

``--forward`` times the policy's forward pass per call against the env steps it serves, and
prints what a double-buffered rollout (the policy acting for one process's envs while the other
steps, no env in the main process) would keep of the bare rate before any update.

    python bench/ppo_speed.py [--steps 16384] [--layouts 1x1 8x1 8x2] [--bare 2] [--stepping]
                              [--forward]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np
import torch as th

from irpo_train.kl_ppo import KLPPOConfig, make_kl_ppo
from irpo_train.policy_io import build_policy, new_spec
from irpo_train.vec_env import make_training_env


class Clock:
    """Wall time spent inside wrapped calls, per label."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, owner, method: str, label: str) -> None:
        inner = getattr(owner, method)

        def timed(*args, **kwargs):
            began = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - began

        setattr(owner, method, timed)


def steps_per_second(n_envs: int, processes: int, steps: int,
                     clock: Clock | None = None) -> float:
    """Training env steps per second; with ``clock``, the time in the envs' ``step`` (waiting
    for them included) and in PPO's update, of the timed part."""
    env = make_training_env("reach", n_envs, processes, normalize_reward=True, gamma=0.98)
    th.manual_seed(0)
    init = build_policy(new_spec(env.observation_space, env.action_space, net_arch=[256, 256],
                                 use_sde=True))
    config = KLPPOConfig(total_timesteps=steps, value_warmup_steps=0, n_envs=n_envs,
                         env_processes=processes, n_steps=256, batch_size=256, n_epochs=5)
    model = make_kl_ppo(env, init, config)
    model.learn(256 * n_envs)  # start-up: processes, first reset, first update
    if clock is not None:
        clock.wrap(model.env, "step", "envs")  # step_async + step_wait, through the wrappers
        clock.wrap(model, "train", "update")
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - started
    env.close()
    return steps / seconds


def _bare_worker(args) -> int:
    """Step ``n_envs`` envs of Reach ``steps`` times in all with random actions; returns the
    steps taken (after a reset each, outside the timing that the caller does)."""
    n_envs, steps, seed, start = args
    from irpo_train.vec_env import task_env

    envs = [task_env("reach") for _ in range(n_envs)]
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
        env.action_space.seed(seed + i)
    start.wait()  # every process starts stepping at once
    done = 0
    while done < steps:
        for env in envs:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
            done += 1
    for env in envs:
        env.close()
    return done


def bare_steps_per_second(n_envs: int, processes: int, steps: int) -> float:
    """Env steps per second of ``processes`` bare processes side by side (wall clock)."""
    ctx = mp.get_context("fork")
    with ctx.Manager() as manager:
        start = manager.Barrier(processes + 1)
        with ctx.Pool(processes) as pool:
            share = [(n_envs // processes, steps // processes, 100 * i, start)
                     for i in range(processes)]
            result = pool.map_async(_bare_worker, share)
            start.wait()
            began = time.perf_counter()
            done = sum(result.get())
            seconds = time.perf_counter() - began
    return done / seconds


def stepping_steps_per_second(n_envs: int, processes: int, steps: int) -> float:
    """Env steps per second of the training layout's vec env alone (random actions, no policy,
    no update): what every env waiting for the slowest at each step leaves of the bare rate."""
    env = make_training_env("reach", n_envs, processes, normalize_reward=True, gamma=0.98)
    env.seed(0)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(64):  # start-up: every process stepping
        env.step(rng.uniform(-1, 1, (n_envs, 3)).astype(np.float32))
    started = time.perf_counter()
    for _ in range(steps // n_envs):
        env.step(rng.uniform(-1, 1, (n_envs, 3)).astype(np.float32))
    seconds = time.perf_counter() - started
    env.close()
    return (steps // n_envs) * n_envs / seconds


def forward_seconds(batch: int, calls: int = 2000) -> float:
    """Seconds per call of the training policy's forward pass (SB3's ``policy(obs)``: action,
    value and log-probability) on ``batch`` observations of Reach, no gradients."""
    from irpo_train.vec_env import task_env

    env = task_env("reach")
    th.manual_seed(0)
    policy = build_policy(new_spec(env.observation_space, env.action_space, net_arch=[256, 256],
                                   use_sde=True))
    policy.reset_noise(batch)
    obs = th.as_tensor(np.random.default_rng(0).normal(
        size=(batch, env.observation_space.shape[0])).astype(np.float32))
    with th.no_grad():
        for _ in range(100):
            policy(obs)
        began = time.perf_counter()
        for _ in range(calls):
            policy(obs)
    env.close()
    return (time.perf_counter() - began) / calls


def print_forward(bare: float, update_per_step: float | None) -> None:
    """The policy's forward pass against the env steps it serves, and what a double-buffered
    rollout (every env in 2 worker processes of 4; the policy acting for one worker's envs while
    the other steps) would keep of the bare rate: each worker waits, per step, for one forward
    pass on its 4 observations (the buffer and the pipes not counted), and PPO's update (as
    timed in the 8x2 layout) runs after each rollout while both wait."""
    four, eight = forward_seconds(4), forward_seconds(8)
    cycle = 4 / (bare / 2)  # one process's 4 env steps at the bare rate
    print(f"  forward pass, 4 observations / 8: {four / eight:.2f}x (a cost per call)")
    print(f"  forward pass for 4 observations / the 4 env steps it serves: {four / cycle:.3f}")
    print(f"  double-buffered rollout, no update / bare: {cycle / (cycle + four):.2f}x")
    if update_per_step is not None:
        per_step = (cycle + four) / 8 + update_per_step
        print(f"  double-buffered rollout with the 8x2 update / bare: "
              f"{1 / bare / per_step:.2f}x (target >= 0.8x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16_384,
                        help="timed env steps of each layout, and of the bare and stepping runs "
                        "(default: %(default)s)")
    parser.add_argument("--layouts", nargs="+", default=["1x1", "8x1", "8x2"],
                        help="the layouts trained, each ENVSxPROCESSES: envs stepped by that many "
                        "worker processes (default: %(default)s)")
    parser.add_argument("--bare", type=int, default=2,
                        help="processes of the bare-env baseline (0: none; default: %(default)s)")
    parser.add_argument("--stepping", action="store_true",
                        help="also step the training layouts' envs alone (no policy, no update)")
    parser.add_argument("--forward", action="store_true",
                        help="also time the policy's forward pass against the env steps, and bound "
                        "a double-buffered rollout (needs --bare; the 8x2 layout adds its update)")
    args = parser.parse_args()
    rates, clocks = {}, {}
    for layout in args.layouts:
        n_envs, processes = (int(x) for x in layout.split("x"))
        clocks[layout] = Clock()
        rates[layout] = steps_per_second(n_envs, processes, args.steps, clocks[layout])
    base = rates.get("1x1") or next(iter(rates.values()))
    print(f"KL-PPO on Reach, {args.steps} env steps per layout (rollout 256 per env, "
          f"minibatch 256, 5 epochs)")
    for layout, rate in rates.items():
        n_envs, processes = layout.split("x")
        spent = clocks[layout].seconds
        total = args.steps / rate
        shares = ", ".join(f"{label} {spent.get(label, 0.0) / total:.0%}"
                           for label in ("envs", "update"))
        rest = 1 - sum(spent.values()) / total
        print(f"  {n_envs} env(s) on {processes} process(es): {rate:7.0f} steps/s   "
              f"{rate / base:.2f}x one env   (time in {shares}, policy and buffer {rest:.0%})")
    if args.bare:
        bare = bare_steps_per_second(8, args.bare, args.steps)
        print(f"  bare: 8 envs on {args.bare} process(es), random actions: {bare:7.0f} steps/s")
        for layout, rate in rates.items():
            if int(layout.split("x")[1]) == args.bare:
                print(f"  training {layout} / bare: {rate / bare:.2f}x (target >= 0.8x)")
                if args.stepping:
                    alone = stepping_steps_per_second(*(int(x) for x in layout.split("x")),
                                                      args.steps)
                    print(f"  stepping {layout} alone (random actions) / bare: "
                          f"{alone / bare:.2f}x")
        if args.forward:
            update = clocks["8x2"].seconds.get("update") if "8x2" in clocks else None
            print_forward(bare, None if update is None else update / args.steps)


if __name__ == "__main__":
    main()
