"""Env steps per second against the bare simulator loop each env wraps, side by side in one run.

- ``attitude``: ``make_env("attitude")`` (the registered env with Gymnasium's wrappers, as the
  trainers make it) against the bare JSBSim loop: the same F-16 setup (:class:`F16`'s reset),
  then per env step the four commands the env sets (through property nodes) and 12
  ``FGFDMExec.run()`` calls, nothing else.
- ``reach``: ``make_env("reach")`` against the bare PyBullet loop on a world of its own built
  the same way (a second ``ReachEnv``): per step the calls the env needs (the end effector's
  link state, the IK, the motor targets, 20 ``stepSimulation``), straight through ``pybullet``.

Both loops replay the same episodes: seeded resets and seeded random actions, each episode as
long as the env ran it in a first untimed pass, so that the simulators fly and move the same
trajectories (the bench stops if the bare loop ends an episode anywhere but where the env did).
Steps are timed apart from resets. A round replays every episode in both loops, the two taking
turns episode by episode (env first, then bare first), so that each pair is a fraction of a
second apart on this machine, whose rates drift from one minute to the next; the ratio of a
round is the env's steps/s over the bare loop's, and the medians over rounds are printed with
every round's ratio, in wall time and in process CPU time (which other processes on the machine
disturb less). Resets are printed apart: the env's against the bare setup (the same JSBSim
load and trim, the same PyBullet state restore). For attitude, a breakdown follows: the FDM's
own part of a step alone and with the env's Python work between its steps, and that work's own
time (:func:`attitude_breakdown`).

    nice -n 5 python bench/env_speed.py [--steps 2000] [--rounds 5] [--tasks attitude,reach]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from irpo_train.tasks import make_env
from irpo_train.tasks.attitude import FDM_STEPS
from irpo_train.tasks.jsbsim_f16 import F16
from irpo_train.tasks.reach import ReachEnv


@dataclass
class Episode:
    """One replayed episode: its reset seed and the actions the env took before it ended."""

    seed: int
    actions: np.ndarray


@dataclass
class Run:
    """One episode in one loop: wall and CPU seconds of its steps, its reset's wall seconds and
    where it ended."""

    wall: float
    cpu: float
    reset: float
    end: tuple


class Clock:
    """Wall and CPU time of a block: ``with Clock() as c: ...; c.wall, c.cpu``."""

    def __enter__(self) -> Clock:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self._wall
        self.cpu = time.process_time() - self._cpu


def plan(env, steps: int, action_dim: int, scale: float) -> list[Episode]:
    """Seeded episodes of random actions, run once on ``env`` to learn where each ends, until
    they hold ``steps`` steps in all."""
    episodes, total, seed = [], 0, 0
    while total < steps:
        actions = np.random.default_rng(seed).uniform(-scale, scale, (steps - total, action_dim))
        actions = actions.astype(np.float32)
        env.reset(seed=seed)
        n = 0
        for a in actions:
            n += 1
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
        episodes.append(Episode(seed, actions[:n]))
        total, seed = total + n, seed + 1
    return episodes


def env_episode(env, end: Callable[[], tuple]) -> Callable[[Episode], Run]:
    """One episode of the env: reset with its seed, then its actions; ``end()`` reads where it
    ended."""

    def run(ep: Episode) -> Run:
        with Clock() as reset:
            env.reset(seed=ep.seed)
        step = env.step
        with Clock() as c:
            for a in ep.actions:
                step(a)
        return Run(c.wall, c.cpu, reset.wall, end())

    return run


# -- attitude ---------------------------------------------------------------------------------

ATTITUDE_COMMANDS = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                     "fcs/throttle-cmd-norm")


def attitude_commands(actions: np.ndarray) -> list[tuple[float, ...]]:
    """The FDM commands of env actions (the env's mapping: clip, throttle = (a + 1) / 2)."""
    a = np.clip(actions.astype(np.float64), -1.0, 1.0)
    throttle = np.clip((a[:, 3] + 1.0) / 2.0, 0.0, 1.0)
    return [tuple(x) for x in np.column_stack([a[:, :3], throttle]).tolist()]


def attitude_end(fdm) -> tuple:
    return tuple(float(fdm[p]) for p in ("position/h-sl-meters", "velocities/vt-fps",
                                         "attitude/phi-deg"))


def command_setters(fdm) -> list[Callable[[float], None]]:
    """The setters of the four command properties, through their property nodes."""
    nodes = fdm.get_property_manager()
    return [nodes.get_node(p).set_double_value for p in ATTITUDE_COMMANDS]


def bare_fdm_episode(f16: F16) -> Callable[[Episode], Run]:
    """One episode of the bare JSBSim loop: set the four commands and run 12 FDM steps per env
    step."""

    def run(ep: Episode) -> Run:
        commands = attitude_commands(ep.actions)
        with Clock() as reset:
            f16.reset()
        fdm = f16.fdm
        aileron, elevator, rudder, throttle = command_setters(fdm)
        fdm_run, inner = fdm.run, range(FDM_STEPS)
        with Clock() as c:
            for a, e, r, t in commands:
                aileron(a)
                elevator(e)
                rudder(r)
                throttle(t)
                for _ in inner:
                    fdm_run()
        return Run(c.wall, c.cpu, reset.wall, attitude_end(fdm))

    return run


def attitude_loops(steps: int) -> tuple[list[Episode], Callable, Callable]:
    env = make_env("attitude")
    episodes = plan(env, steps, 4, 0.2)
    return (episodes, env_episode(env, lambda: attitude_end(env.unwrapped.f16.fdm)),
            bare_fdm_episode(F16()))


class FixedReading:
    """An :class:`F16` stand-in whose steps cost nothing: ``advance`` returns one reading, so
    the env's step runs only its own Python (commands, reward, ends, observation, info)."""

    def __init__(self, reading: tuple) -> None:
        self.reading = reading

    def set_controls(self, *commands: float) -> None:
        pass

    def advance(self, n: int) -> tuple:
        return self.reading


def attitude_breakdown(steps: int, rounds: int) -> None:
    """Where the env's step time goes beyond the FDM's, per step, medians over ``rounds``:
    the FDM part alone (four commands and 12 ``run()``, as the bare loop), the same FDM part
    when the env's own Python step work runs between its steps (the env's ``step`` on a
    :class:`FixedReading`), and that Python work itself. The first two differ by what the
    interpreter's work costs the flight model in caches, the third is the wrapper's own time.
    Last, the floor: the FDM behind :class:`F16`'s own command setting and state read, with no
    env around it."""
    env = make_env("attitude").unwrapped
    env.reset(seed=0)
    f16, stand_in = env.f16, FixedReading(env.f16.read())
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, (steps, 4)).astype(np.float32)
    commands = attitude_commands(actions)

    def python_step() -> None:
        env.f16 = stand_in
        env.step(actions[0])
        env.f16 = f16

    def fdm_part(between: Callable[[], None] | None) -> float:
        bare = F16()
        bare.reset()
        fdm = bare.fdm
        aileron, elevator, rudder, throttle = command_setters(fdm)
        fdm_run, clock, spent = fdm.run, time.perf_counter, 0.0
        for a, e, r, t in commands:
            start = clock()
            aileron(a)
            elevator(e)
            rudder(r)
            throttle(t)
            for _ in range(FDM_STEPS):
                fdm_run()
            spent += clock() - start
            if between is not None:
                between()
        return spent / len(commands)

    def wrapped_fdm() -> float:
        """The FDM behind the wrapper's own calls (:meth:`F16.set_controls` with its clipping,
        then :meth:`F16.advance`: 12 ``run()``, the state read and checked), nothing else: the
        least any env of this simulator does per step."""
        bare = F16()
        bare.reset()
        clock, spent = time.perf_counter, 0.0
        for a, e, r, t in commands:
            start = clock()
            bare.set_controls(a, e, r, t)
            bare.advance(FDM_STEPS)
            spent += clock() - start
        return spent / len(commands)

    def python_alone() -> float:
        start = time.perf_counter()
        for _ in range(steps):
            python_step()
        return (time.perf_counter() - start) / steps

    alone, after, own, wrapped = [], [], [], []
    for _ in range(rounds):
        alone.append(fdm_part(None))
        after.append(fdm_part(python_step))
        own.append(python_alone())
        wrapped.append(wrapped_fdm())
    fdm, slowed, py, least = (1e6 * float(np.median(x)) for x in (alone, after, own, wrapped))
    print(f"  where the time goes (us a step, medians of {rounds} rounds of {steps}): the FDM "
          f"part {fdm:.1f} alone, {slowed:.1f} with the env's Python between its steps "
          f"(+{100 * (slowed / fdm - 1):.0f}%); that Python itself {py:.1f} "
          f"({100 * py / fdm:.0f}% of the FDM's) when run alone")
    print(f"  env / bare these allow: {fdm / (slowed + py):.2f}x (the Python's own time alone "
          f"would allow {fdm / (fdm + py):.2f}x)")
    print(f"  the FDM behind F16's own commands and state read, nothing else: {least:.1f} us a "
          f"step, {fdm / least:.2f}x the bare loop (what any env of this wrapper could reach)")


# -- reach ------------------------------------------------------------------------------------

EE_LINK = 11
"""panda-gym's Panda end-effector link."""
EE_DOWN = (1.0, 0.0, 0.0, 0.0)
"""The end-effector orientation panda-gym's IK asks for."""


def bare_pybullet_episode(world: ReachEnv) -> Callable[[Episode], Run]:
    """One episode of the bare PyBullet loop: per step the IK toward the displaced end effector,
    the motor targets, the substeps and the end effector's state, through ``pybullet`` itself."""
    import pybullet  # here: irpo_train.tasks.reach imported it first, silencing its banner

    client = world.sim.physics_client._client
    body = world.sim._bodies_idx[world.robot.body_name]
    joints = world.robot.joint_indices.tolist()
    forces = world.robot.joint_forces.tolist()
    substeps = range(world.sim.n_substeps)
    link_state, ik = pybullet.getLinkState, pybullet.calculateInverseKinematics
    motors, step = pybullet.setJointMotorControlArray, pybullet.stepSimulation
    control = pybullet.POSITION_CONTROL

    def run(ep: Episode) -> Run:
        moves = (np.clip(ep.actions, -1.0, 1.0) * 0.05).tolist()
        with Clock() as reset:  # (the world is held here: its client closes with it)
            pybullet.restoreState(stateId=world._start_state, physicsClientId=client)
        with Clock() as c:
            x, y, z = link_state(body, EE_LINK, physicsClientId=client)[0]
            for dx, dy, dz in moves:
                target = (x + dx, y + dy, max(0.0, z + dz))
                arm = ik(body, EE_LINK, target, EE_DOWN, physicsClientId=client)
                motors(body, joints, control, targetPositions=[*arm[:7], 0.0, 0.0],
                       forces=forces, physicsClientId=client)
                for _ in substeps:
                    step(physicsClientId=client)
                x, y, z = link_state(body, EE_LINK, computeLinkVelocity=1,
                                     physicsClientId=client)[0]
        return Run(c.wall, c.cpu, reset.wall, (x, y, z))

    return run


def reach_loops(steps: int) -> tuple[list[Episode], Callable, Callable]:
    env = make_env("reach")
    episodes = plan(env, steps, 3, 1.0)
    world = ReachEnv()
    world.reset(seed=0)
    end = lambda: tuple(float(x) for x in env.unwrapped.robot.get_ee_position())  # noqa: E731
    return episodes, env_episode(env, end), bare_pybullet_episode(world)


LOOPS = {"attitude": (attitude_loops, "the bare FDM loop (12 run() per step)"),
         "reach": (reach_loops, "the bare PyBullet loop (IK, motors, 20 stepSimulation)")}


def one_round(task: str, episodes: list[Episode], env_run: Callable, bare_run: Callable
              ) -> tuple[list[Run], list[Run]]:
    """Every episode in both loops, taking turns: env first on even episodes, bare first on odd
    ones."""
    envs, bares = [], []
    for i, ep in enumerate(episodes):
        if i % 2 == 0:
            envs.append(env_run(ep))
            bares.append(bare_run(ep))
        else:
            bares.append(bare_run(ep))
            envs.append(env_run(ep))
        if envs[-1].end != bares[-1].end:
            raise SystemExit(f"{task}: the bare loop left the env's trajectory in episode {i}")
    return envs, bares


def compare(task: str, steps: int, rounds: int) -> None:
    """Rounds of the env and its bare loop; medians and every round's ratio."""
    build, bare_name = LOOPS[task]
    episodes, env_run, bare_run = build(steps)
    total = sum(len(ep.actions) for ep in episodes)
    rates: dict[str, list[float]] = {"env": [], "bare": []}
    ratios, cpu_ratios = [], []
    resets: dict[str, list[float]] = {"env": [], "bare": []}
    for _ in range(rounds):
        envs, bares = one_round(task, episodes, env_run, bare_run)
        for name, runs in (("env", envs), ("bare", bares)):
            rates[name].append(total / sum(r.wall for r in runs))
            resets[name].extend(1e3 * r.reset for r in runs)
        ratios.append(rates["env"][-1] / rates["bare"][-1])
        cpu_ratios.append(sum(r.cpu for r in bares) / sum(r.cpu for r in envs))
    env_rate, bare_rate = float(np.median(rates["env"])), float(np.median(rates["bare"]))
    print(f"{task}: env {env_rate:,.0f} steps/s, {bare_name} {bare_rate:,.0f} steps/s "
          f"(medians of {rounds} rounds of {total} steps, {len(episodes)} episodes)")
    print(f"  env / bare: {np.median(ratios):.2f}x median (target >= 0.9x; rounds "
          + ", ".join(f"{x:.2f}" for x in ratios) + f"); in CPU time {np.median(cpu_ratios):.2f}x"
          + " (rounds " + ", ".join(f"{x:.2f}" for x in cpu_ratios) + ")")
    print(f"  reset: env {np.median(resets['env']):.1f} ms, bare setup "
          f"{np.median(resets['bare']):.1f} ms (medians over episodes)")


OPTIONS = (("--steps", 2000, "env steps per loop and round"),
           ("--rounds", 5, "rounds, each replaying every episode in both loops"),
           ("--tasks", ",".join(LOOPS), "tasks to time, comma-separated"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for flag, default, text in OPTIONS:
        parser.add_argument(flag, type=type(default), default=default,
                            help=f"{text} (default: %(default)s)")
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        parser.error("--steps and --rounds must be >= 1")
    tasks = args.tasks.split(",")
    unknown = sorted(set(tasks) - set(LOOPS))
    if unknown:
        parser.error(f"unknown task(s) {', '.join(unknown)}; known: {', '.join(LOOPS)}")
    for task in tasks:
        compare(task, args.steps, args.rounds)
        if task == "attitude":
            attitude_breakdown(min(args.steps, 1000), args.rounds)


if __name__ == "__main__":
    main()
