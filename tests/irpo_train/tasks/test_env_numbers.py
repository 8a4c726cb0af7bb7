"""The envs give the same numbers as the code they were measured against: seeded episodes of
``irpo/Attitude-v0`` and ``irpo/Reach-v0``, recorded step by step (observations, rewards,
terminated, truncated, every info value and its Python type) into ``data/env_episodes.npz``
by the envs as they were before their step was made faster, and compared here for exact
equality (floats bit for bit).

The episodes cover each way an episode ends: truncation, success, a crash and an extreme state
(attitude), a drawn and a given goal (``reset(options={"goal": g})``), clipped actions, several
episodes on one env, the attitude play env and a Reach arm pressed into the table.

    python tests/irpo_train/tasks/test_env_numbers.py   # rewrites the fixture from this code
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

FIXTURE = Path(__file__).parent / "data" / "env_episodes.npz"

Actor = Callable[[dict[str, np.ndarray], np.random.Generator], np.ndarray]


def _uniform(scale: float) -> Actor:
    return lambda obs, rng: rng.uniform(-scale, scale, 4)


def _constant(action: tuple[float, ...]) -> Actor:
    return lambda obs, rng: np.array(action, np.float32)


def _demonstrator(task: str) -> Actor:
    from irpo_train.tasks import make_demonstrator

    pilot = make_demonstrator(task, "pid")
    return lambda obs, rng: pilot(obs)


def _pressed_down(obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    return np.array([*rng.uniform(-1.0, 1.0, 2), -1.0], np.float32)


def _row(prefix: str, obs: dict[str, np.ndarray], info: dict[str, Any], **scalars: Any
         ) -> dict[str, Any]:
    row = {f"{prefix}obs/{k}": v for k, v in obs.items()}
    row.update({f"{prefix}{k}": v for k, v in scalars.items()})
    row.update({f"{prefix}info/{k}": v for k, v in info.items()})
    return row


def _episode(env: Any, reset: dict[str, Any], actor: Actor, seed: int, max_steps: int
             ) -> Iterator[dict[str, Any]]:
    """The reset's row, then one row per step until the episode ends or ``max_steps``."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(**reset)
    yield _row("reset/", obs, info)
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(actor(obs, rng))
        yield _row("", obs, info, reward=reward, terminated=terminated, truncated=truncated)
        if terminated or truncated:
            return


def _columns(rows: list[dict[str, Any]], name: str) -> dict[str, np.ndarray]:
    """Rows of one episode as arrays: numbers stacked, strings with "" for None, and per row
    the Python type of every value, so that a float turned into a numpy float counts as a
    change."""
    out: dict[str, np.ndarray] = {}
    for key in dict.fromkeys(k for row in rows for k in row):
        values = [row[key] for row in rows if key in row]
        if any(isinstance(v, str) or v is None for v in values):
            out[f"{name}/{key}"] = np.array(["" if v is None else v for v in values])
        else:
            out[f"{name}/{key}"] = np.array(values)
    out[f"{name}/types"] = np.array([";".join(f"{k}={type(v).__module__}.{type(v).__name__}"
                                              for k, v in row.items()) for row in rows])
    return out


def attitude_episodes() -> dict[str, np.ndarray]:
    from irpo_train.tasks import make_env
    from irpo_train.tasks.attitude import AttitudePlay

    env = make_env("attitude")
    episodes = [
        ("truncated", {"seed": 3}, _uniform(1.5), 3, 500),
        ("crash", {"seed": 4}, _uniform(0.3), 4, 500),
        ("success", {"options": {"goal": (220.0, 10.0, 30.0)}}, _demonstrator("attitude"), 0,
         500),
        ("extreme", {"options": {"goal": (180.0, -30.0, 45.0), "heading": 40.0}},
         _constant((0.0, -1.0, 0.0, -1.0)), 0, 500),
        ("drawn_pid", {}, _demonstrator("attitude"), 0, 120),
    ]
    out: dict[str, np.ndarray] = {}
    for name, reset, actor, seed, steps in episodes:
        out.update(_columns(list(_episode(env, reset, actor, seed, steps)), f"attitude/{name}"))
    env.close()
    play = AttitudePlay(seed=2)
    play_env = play.make_env()
    rows = list(_episode(play_env, {"options": {"goal": play.start_goal}},
                         lambda obs, rng: play(obs), 0, 250))
    out.update(_columns(rows, "attitude/play"))
    return out


def reach_episodes() -> dict[str, np.ndarray]:
    from irpo_train.tasks import make_env

    env = make_env("reach")
    episodes = [
        ("truncated", {"seed": 5}, lambda obs, rng: rng.uniform(-1.5, 1.5, 3), 5, 60),
        ("success", {"options": {"goal": (0.05, -0.11, 0.24)}}, _demonstrator("reach"), 0, 60),
        ("table", {}, _pressed_down, 6, 60),
        ("drawn_pid", {"seed": 5}, _demonstrator("reach"), 0, 60),
        ("next_draw", {}, _demonstrator("reach"), 0, 60),
    ]
    out: dict[str, np.ndarray] = {}
    for name, reset, actor, seed, steps in episodes:
        out.update(_columns(list(_episode(env, reset, actor, seed, steps)), f"reach/{name}"))
    env.close()
    return out


RECORDERS = {"attitude": attitude_episodes, "reach": reach_episodes}


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("task", sorted(RECORDERS))
def test_seeded_episodes_give_the_recorded_numbers(task, reference) -> None:
    now = RECORDERS[task]()
    recorded = {k: v for k, v in reference.items() if k.startswith(f"{task}/")}
    assert sorted(now) == sorted(recorded)
    for key, want in recorded.items():
        got = now[key]
        assert got.dtype == want.dtype and got.shape == want.shape, key
        assert np.array_equal(got, want), f"{key}: first difference at step " \
            f"{np.flatnonzero(np.any((got != want).reshape(len(got), -1), axis=1))[:1]}"


@pytest.mark.parametrize("reward_type, threshold", [("sparse", 0.01), ("dense", 0.05)])
def test_a_reach_step_is_panda_gyms_own(reward_type, threshold) -> None:
    """The fast step against panda-gym's own calls (``Panda.set_action``, ``PyBullet.step``,
    ``RobotTaskEnv._get_obs``, ``Reach.is_success`` and ``compute_reward``) on a twin env, for
    both reward types: the same observations, rewards and ends, bit for bit."""
    from panda_gym.envs.core import RobotTaskEnv

    from irpo_train.tasks.reach import ReachEnv

    fast, twin = (ReachEnv(reward_type=reward_type, distance_threshold=threshold)
                  for _ in range(2))
    rng = np.random.default_rng(11)
    for seed in range(3):
        fast.reset(seed=seed)
        twin.reset(seed=seed)
        for _ in range(40):
            action = rng.uniform(-1.3, 1.3, 3).astype(np.float32)
            obs, reward, terminated, _, info = fast.step(action)
            twin.robot.set_action(action)
            twin.sim.step()
            want = RobotTaskEnv._get_obs(twin)
            goal = twin.task.get_goal()
            assert all(obs[k].tobytes() == want[k].tobytes() for k in want)
            assert terminated is info["is_success"] is bool(
                twin.task.is_success(want["achieved_goal"], goal))
            assert np.float64(reward).tobytes() == np.float64(float(
                twin.task.compute_reward(want["achieved_goal"], goal, {}))).tobytes()
    fast.close()
    twin.close()


def test_the_fixture_covers_every_ending(reference) -> None:
    """The recorded episodes end in each way the envs can end a flight or a reach."""
    endings = {k: str(reference[k][-1]) for k in reference if k.endswith("/info/termination")}
    assert set(endings.values()) >= {"", "success", "crash", "extreme_state"}
    assert reference["attitude/truncated/truncated"][-1]
    assert reference["reach/truncated/truncated"][-1]
    assert reference["reach/success/info/is_success"][-1]
    assert reference["attitude/play/reward"].size == 250


if __name__ == "__main__":
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **attitude_episodes(), **reach_episodes())
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size:,} bytes)")
