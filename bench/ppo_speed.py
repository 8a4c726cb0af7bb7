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
time went, over all repeats: in the envs' ``step`` (the worker processes' stepping and the
pipes), in PPO's update (``train``), and the rest (the policy's forward passes and the rollout
buffer).

Below each trained layout with as many processes as the bare run, two ceilings from the same run:
a rollout at the bare rate (nothing lost to the policy, the buffer or the pipes) followed by the
layout's update as timed (its mean over the repeats), and by the least an update of the same
size can cost (one forward and backward pass of both networks and an Adam step per minibatch,
no KL term, no PPO bookkeeping).
PPO's next rollout needs the updated policy, so the update cannot overlap the stepping: these
ceilings bound any rollout path on this machine. The update runs on ``--update-threads`` torch
threads (the Reach presets' ``update_threads``: the env processes wait meanwhile, so the second
core is free), the rollout on one.

``--repeats N`` measures every layout and the bare envs N times, in turn, and prints the median
of each and every repeat's ratio to the bare envs of the same repeat: this machine's rates drift
by 10-20% from one minute to the next. ``--interleave N`` pairs them closer: one training run of
8 envs and the bare processes stay alive side by side, each waiting while the other runs, and
one rollout and update (2048 env steps) alternates with 2048 bare steps N times; each pair's
ratio is of two measurements a few seconds apart, and the median and quartiles are printed.

    python bench/ppo_speed.py [--steps 16384] [--layouts 1x1 8x2:sb3 8x2] [--bare 2]
                              [--stepping] [--repeats 3] [--update-threads 2]
                              [--interleave 40]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np
import torch as th

from irpo_train.algos.kl_ppo import ADAM_KWARGS, make_kl_ppo, torch_threads
from irpo_train.envs.vec_env import make_training_env
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.task.ppo_config import KLPPOConfig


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


def steps_per_second(n_envs: int, processes: int, steps: int, clock: Clock | None = None,
                     grouped: bool = True, update_threads: int | None = None) -> float:
    """Training env steps per second, rollouts collected in groups where the envs step
    (``grouped``) or by SB3's step-by-step loop; with ``clock``, the time in the rollouts
    (stepping, the policy, the buffer), in the envs' ``step`` within them (SB3's loop only:
    the grouped path steps inside its processes) and in PPO's update, of the timed part;
    ``update_threads``: torch's threads in the update (None: one, as in the rollout)."""
    model = started_model(n_envs, processes, grouped, update_threads)
    if clock is not None:
        clock.wrap(model.env, "step", "envs")  # step_async + step_wait, through the wrappers
        clock.wrap(model, "collect_rollouts", "rollout")
        clock.wrap(model, "train", "update")
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - started
    model.env.close()
    return steps / seconds


def started_model(n_envs: int, processes: int, grouped: bool, update_threads: int | None,
                  executor: str = "local"):
    """The benched KL-PPO model on Reach, after one rollout and update (the processes, or with
    ``executor="ray"`` the actors, started, the first reset done)."""
    env = make_training_env("reach", n_envs, processes, normalize_reward=True, gamma=0.98,
                            executor=executor)
    th.manual_seed(0)
    init = build_policy(new_spec(env.observation_space, env.action_space, net_arch=[256, 256],
                                 use_sde=True))
    config = KLPPOConfig(total_timesteps=256 * n_envs, value_warmup_steps=0, n_envs=n_envs,
                         env_processes=processes, n_steps=256, batch_size=256, n_epochs=5,
                         rollout_in_groups=grouped, update_threads=update_threads)
    model = make_kl_ppo(env, init, config)
    model.learn(256 * n_envs)
    return model


def _bare_envs(n_envs: int, seed: int) -> list:
    """``n_envs`` envs of Reach, reset with seeds ``seed``, ``seed + 1``, … (actions too)."""
    from irpo_train.envs.vec_env import task_env

    envs = [task_env("reach") for _ in range(n_envs)]
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
        env.action_space.seed(seed + i)
    return envs


def _step_bare(envs: list, steps: int) -> int:
    """Step ``envs`` in turn with random actions, ``steps`` steps in all (rounded up to whole
    turns), each finished episode reset; returns the steps taken."""
    done = 0
    while done < steps:
        for env in envs:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
            done += 1
    return done


def _bare_loop(remote, n_envs: int, seed: int) -> None:
    """A bare process kept alive: on each message ``n``, step its envs ``n`` times in all
    (:func:`_step_bare`) and answer; on None, stop."""
    envs = _bare_envs(n_envs, seed)
    while (steps := remote.recv()) is not None:
        remote.send(_step_bare(envs, steps))
    for env in envs:
        env.close()


def interleaved_ratios(processes: int, chunks: int, update_threads: int | None,
                       grouped: bool = True) -> list[float]:
    """Training 8 envs on ``processes`` processes (rollouts in groups, or SB3's loop) against as
    many bare processes, in turn, one rollout and update (2048 env steps) and then 2048 bare
    steps, ``chunks`` times: each chunk's ratio pairs two measurements a few seconds apart,
    where ``--repeats`` pairs whole runs half a minute apart. Both stay alive throughout; each
    waits while the other runs."""
    ctx = mp.get_context("fork")
    pipes = [ctx.Pipe() for _ in range(processes)]
    bares = [ctx.Process(target=_bare_loop, args=(child, 8 // processes, 100 * i), daemon=True)
             for i, (_, child) in enumerate(pipes)]
    for bare in bares:
        bare.start()
    model = started_model(8, processes, grouped, update_threads)
    ratios = []
    try:
        for _ in range(chunks):
            steps, began = model.num_timesteps, time.perf_counter()
            model.learn(2048, reset_num_timesteps=False)
            trained = (model.num_timesteps - steps) / (time.perf_counter() - began)
            began = time.perf_counter()
            for parent, _ in pipes:
                parent.send(2048 // processes)
            bare = sum(parent.recv() for parent, _ in pipes) / (time.perf_counter() - began)
            ratios.append(trained / bare)
    finally:
        model.env.close()
        for parent, _ in pipes:
            parent.send(None)
        for process in bares:
            process.join()
    return ratios


def _bare_worker(args) -> int:
    """Step ``n_envs`` envs of Reach ``steps`` times in all with random actions; returns the
    steps taken (after a reset each, outside the timing that the caller does)."""
    n_envs, steps, seed, start = args
    envs = _bare_envs(n_envs, seed)
    start.wait()  # every process starts stepping at once
    done = _step_bare(envs, steps)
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


def update_floor_seconds(minibatches: int, batch: int = 256, calls: int = 100,
                         threads: int | None = None) -> float:
    """Seconds of the least work of ``minibatches`` PPO minibatch steps on Reach's policy: per
    minibatch one forward pass of the actor and the critic on ``batch`` observations, a loss
    of both outputs, one backward pass and one step of the trainer's Adam (no π_ref, no
    clipping, no logging), on ``threads`` torch threads (None: as set)."""
    from irpo_train.envs.vec_env import task_env

    env = task_env("reach")
    th.manual_seed(0)
    policy = build_policy(new_spec(env.observation_space, env.action_space, net_arch=[256, 256],
                                   use_sde=True))
    env.close()
    optimizer = th.optim.Adam(policy.parameters(), lr=1e-4, **ADAM_KWARGS)
    obs = th.randn(batch, policy.observation_space.shape[0])

    def step() -> None:
        mean = policy.action_net(policy.mlp_extractor.policy_net(obs))
        value = policy.value_net(policy.mlp_extractor.value_net(obs))
        loss = mean.square().mean() + value.square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    with torch_threads(threads):
        for _ in range(10):
            step()
        began = time.perf_counter()
        for _ in range(calls):
            step()
        return (time.perf_counter() - began) / calls * minibatches


def print_ceilings(bare: float, update_per_step: float, threads: int | None) -> None:
    """The most training can keep of the bare rate when its rollout runs at that rate and only
    the update is added: as timed in the run, and at the update's floor
    (:func:`update_floor_seconds`; 5 epochs of 8 minibatches of 256 per 2048 env steps)."""
    floor_per_step = update_floor_seconds(5 * 8, threads=threads) / 2048
    for label, per_step in (("this run's update", update_per_step),
                            ("the update's floor", floor_per_step)):
        print(f"  ceiling, a rollout at the bare rate plus {label}: "
              f"{1 / (1 + per_step * bare):.2f}x (update {per_step * 2048:.2f} s per 2048 "
              f"steps, the bare envs {2048 / bare:.2f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16_384,
                        help="timed env steps of each layout, and of the bare and stepping runs "
                        "(default: %(default)s)")
    parser.add_argument("--layouts", nargs="+", default=["1x1", "8x2:sb3", "8x2"],
                        help="the layouts trained, each ENVSxPROCESSES: envs stepped by that many "
                        "processes, rollouts collected in groups; ENVSxPROCESSES:sb3 collects them "
                        "with SB3's step-by-step loop (default: %(default)s)")
    parser.add_argument("--bare", type=int, default=2,
                        help="processes of the bare-env baseline (0: none; default: %(default)s)")
    parser.add_argument("--stepping", action="store_true",
                        help="also step the training layouts' envs alone (no policy, no update)")
    parser.add_argument("--update-threads", type=int, default=card_update_threads(),
                        help="torch's threads in PPO's update (default: the Reach card's "
                        "default preset's, %(default)s)")
    parser.add_argument("--interleave", type=int, default=0, metavar="CHUNKS",
                        help="also train each layout of 8 envs on --bare processes against the "
                        "bare envs in turn, one rollout and update against as many bare steps, "
                        "CHUNKS times (0: not; default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="times each layout and the bare envs are measured, in turn; the "
                        "median is printed (default: %(default)s)")
    args = parser.parse_args()
    threads_ok = args.update_threads is None or args.update_threads >= 1
    if args.repeats < 1 or args.steps < 2048 or not threads_ok or args.interleave < 0:
        parser.error("--repeats and --update-threads must be >= 1, --interleave >= 0 and "
                     "--steps >= 2048 (one rollout of 8 envs)")
    layouts = [parse_layout(parser, layout) for layout in args.layouts]
    runs: dict[str, list[float]] = {layout: [] for layout, *_ in layouts}
    clocks = {layout: Clock() for layout, *_ in layouts}
    bares: list[float] = []
    for _ in range(args.repeats):
        for layout, n_envs, processes, grouped in layouts:
            runs[layout].append(steps_per_second(n_envs, processes, args.steps, clocks[layout],
                                                 grouped, args.update_threads))
        if args.bare:
            bares.append(bare_steps_per_second(8, args.bare, args.steps))
    print_rates(args, layouts, runs, clocks, bares)
    if args.interleave and args.bare:
        print_interleaved(args, [(layout, grouped) for layout, n_envs, processes, grouped
                                 in layouts if (n_envs, processes) == (8, args.bare)])


def print_interleaved(args, layouts: list[tuple[str, bool]]) -> None:
    """``--interleave``: each 8-env layout on the bare run's processes against the bare envs,
    chunk by chunk (:func:`interleaved_ratios`)."""
    for layout, grouped in layouts:
        ratios = interleaved_ratios(args.bare, args.interleave, args.update_threads, grouped)
        quartiles = np.percentile(ratios, [25, 75])
        print(f"  interleaved, {layout} / bare, {args.interleave} chunks of 2048 steps: "
              f"median {np.median(ratios):.2f}x (target >= 0.8x; quartiles {quartiles[0]:.2f}"
              f"-{quartiles[1]:.2f}, least {min(ratios):.2f}, most {max(ratios):.2f})")


def card_update_threads() -> int | None:
    """``update_threads`` of the Reach card's default PPO preset."""
    from irpo_train.task.task import Task

    return Task.of("reach").ppo_config().update_threads


def parse_layout(parser: argparse.ArgumentParser, layout: str) -> tuple[str, int, int, bool]:
    """``8x2`` or ``8x2:sb3`` as (the layout, envs, processes, rollouts collected in groups)."""
    shape, _, path = layout.partition(":")
    try:
        n_envs, processes = (int(x) for x in shape.split("x"))
    except ValueError:
        n_envs = processes = 0
    if path not in ("", "sb3") or not 1 <= processes <= n_envs:
        parser.error(f"layout {layout!r}: ENVSxPROCESSES or ENVSxPROCESSES:sb3, "
                     "with 1 <= PROCESSES <= ENVS")
    return layout, n_envs, processes, path != "sb3"


def print_rates(args, layouts, runs: dict[str, list[float]], clocks: dict[str, Clock],
                bares: list[float]) -> None:
    """Each layout's median rate and time shares (all repeats), and against the bare envs
    each repeat's ratio, their median, the ceilings and (``--stepping``) the envs alone."""
    rates = {layout: float(np.median(rates)) for layout, rates in runs.items()}
    base = rates.get("1x1")  # without it, no ratio to one env
    print(f"KL-PPO on Reach, {args.steps} env steps per layout (rollout 256 per env, "
          f"minibatch 256, 5 epochs, {args.update_threads or 1} torch thread(s) in the "
          f"update), median of {args.repeats}")
    for layout, n_envs, processes, grouped in layouts:
        spent = clocks[layout].seconds  # summed over the repeats, as the total
        total = sum(args.steps / rate for rate in runs[layout])
        shares = ", ".join(f"{label} {spent[label] / total:.0%}"
                           for label in ("rollout", "envs", "update") if label in spent)
        how = "grouped rollout" if grouped else "SB3's rollout"
        one = f"{rates[layout] / base:.2f}x one env   " if base else ""
        print(f"  {n_envs} env(s) on {processes} process(es), {how}: {rates[layout]:7.0f} "
              f"steps/s   {one}(time in {shares})")
    if not bares:
        return
    bare = float(np.median(bares))
    print(f"  bare: 8 envs on {args.bare} process(es), random actions: {bare:7.0f} steps/s")
    for layout, n_envs, processes, _ in layouts:
        if processes != args.bare:
            continue
        ratios = [rate / b for rate, b in zip(runs[layout], bares, strict=True)]
        each = ", ".join(f"{r:.2f}" for r in ratios)
        print(f"  training {layout} / bare: {np.median(ratios):.2f}x (target >= 0.8x; "
              f"each repeat: {each})")
        print_ceilings(bare, clocks[layout].seconds["update"] / (args.steps * args.repeats),
                       args.update_threads)
        if f"{layout}:sb3" in runs:  # the same envs with SB3's loop, measured beside it
            paired = [a / b for a, b in zip(runs[layout], runs[f"{layout}:sb3"], strict=True)]
            print(f"  grouped / SB3's rollout, {layout}, paired by repeat: "
                  f"{np.median(paired):.2f}x (each repeat: "
                  f"{', '.join(f'{r:.2f}' for r in paired)})")
        if args.stepping:
            alone = stepping_steps_per_second(n_envs, processes, args.steps)
            print(f"  stepping {layout} alone (random actions) / bare: {alone / bare:.2f}x")


if __name__ == "__main__":
    main()
