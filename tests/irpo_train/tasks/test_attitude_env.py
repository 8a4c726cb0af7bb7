"""irpo/Attitude-v0 and the attitude PID (paper App. C.3)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from irpo_data.base.errors import InvalidData
from irpo_data.task.card import load_task
from irpo_train.tasks import make_env
from irpo_train.tasks.attitude import (
    ROLL_RATE_LIMIT,
    SPEED_LIMITS,
    AttitudeEnv,
    attitude_reward,
    extreme_state,
    unscale_observation,
)
from irpo_train.tasks.jsbsim_f16 import FlightState

TRIM_THROTTLE_ACTION = 2 * 0.2813 - 1  # throttle command of the trim, as an action


@pytest.fixture
def env():
    env = make_env("attitude")
    yield env
    env.close()


@pytest.mark.filterwarnings("ignore:.*not having a spec")
def test_check_env() -> None:
    check_env(AttitudeEnv())
    check_env(make_env("attitude").unwrapped)


def test_reset_starts_trimmed_at_5000_m_and_200_m_s(env) -> None:
    goal = np.array([250.0, 15.0, -40.0])
    obs, info = env.reset(seed=0, options={"goal": goal})
    assert all(v.dtype == np.float32 for v in obs.values())
    np.testing.assert_array_equal(obs["desired_goal"], goal.astype(np.float32))
    phi, theta, psi, v, mu, chi, p, h = unscale_observation(obs["observation"])
    assert v == pytest.approx(200, abs=0.01) and h == pytest.approx(5000, abs=0.01)
    assert abs(mu) < 1e-6 and abs(phi) < 1e-6 and abs(chi) < 1e-6 and abs(psi) < 1e-6
    assert 1.0 < theta < 3.0  # trimmed angle of attack, level flight
    np.testing.assert_allclose(obs["achieved_goal"], [200, 0, 0], atol=1e-3)
    assert info["is_success"] is False and info["termination"] is None
    assert info["difficulty"] == pytest.approx(load_task("attitude").difficulty(goal)[0])


def test_reset_without_goal_draws_a_grid_cell_from_the_seed(env) -> None:
    grid = load_task("attitude").grid
    a = env.reset(seed=5)[0]["desired_goal"]
    b = env.reset(seed=5)[0]["desired_goal"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(grid.centers(grid.goal_key(a[None]))[0], a)
    goals = {tuple(env.reset()[0]["desired_goal"]) for _ in range(5)}
    assert len(goals) > 1


@pytest.mark.parametrize("goal", [[200, 0], [200, np.nan, 0], [200, 95, 0], [-5, 0, 0]])
def test_bad_goal_is_refused(env, goal) -> None:
    with pytest.raises(InvalidData):
        env.reset(options={"goal": goal})


def test_holding_the_start_state_succeeds_after_one_second(env) -> None:
    """Goal = start state: trim controls keep it, success at the first full 10-step window."""
    env.reset(seed=0, options={"goal": [200.0, 0.0, 0.0]})
    action = np.array([0, 0, 0, TRIM_THROTTLE_ACTION], np.float32)
    for t in range(1, 11):
        obs, reward, terminated, truncated, info = env.step(action)
        assert reward == pytest.approx(
            attitude_reward(obs["achieved_goal"], obs["desired_goal"]), abs=1e-3)  # float32 obs
        assert reward > -0.05
        if t < 10:
            assert not terminated and info["termination"] is None
    assert terminated and info["termination"] == "success" and info["is_success"] is True


def test_pushing_over_low_down_crashes() -> None:
    env = make_env("attitude", start_altitude=300.0)
    env.reset(seed=0, options={"goal": [200.0, 30.0, 0.0]})
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.array([0, 1, 0, 1], np.float32))
        if terminated or truncated:
            break
    assert terminated and info["termination"] == "crash" and not info["is_success"]


def _state(**kw: float) -> FlightState:
    base = dict(phi=0, theta=2, psi=0, v=200, mu=0, chi=0, p=0, h=5000, v_ned=(200, 0, 0))
    return FlightState(**{**base, **kw})


def test_extreme_states() -> None:
    assert not extreme_state(_state())
    assert extreme_state(_state(v=SPEED_LIMITS[0] - 1))
    assert extreme_state(_state(v=SPEED_LIMITS[1] + 1))
    assert extreme_state(_state(p=-(ROLL_RATE_LIMIT + 0.1)))
    assert extreme_state(_state(h=25000))


def test_truncates_at_400_steps(env) -> None:
    env.reset(seed=0, options={"goal": [300.0, 0.0, 180.0 - 10]})
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(
            np.array([0, 0, 0, TRIM_THROTTLE_ACTION], np.float32))
        steps += 1
        assert not terminated
    assert steps == 400 and info["termination"] is None


def test_compute_reward_matches_the_step_reward(env) -> None:
    env.reset(seed=0, options={"goal": [220.0, 10.0, 30.0]})
    obs, reward, *_ = env.step(np.array([0.3, -0.2, 0, 0.5], np.float32))
    batch = env.unwrapped.compute_reward(obs["achieved_goal"][None], obs["desired_goal"][None])
    assert batch.shape == (1,) and batch[0] == pytest.approx(reward, abs=1e-5)


EASY_GOALS = [
    (200, 0, 20),     # a small turn
    (190, 0, 0),      # a little slower
    (210, 5, -30),    # faster, climbing a little, turning left
    (200, 20, 0),     # a gentle climb
    (180, 15, 60),    # climbing turn
    (220, -10, 10),   # shallow dive
]


def test_pid_succeeds_on_easy_goals(fly) -> None:
    success, length, termination = fly("attitude", np.array(EASY_GOALS, float))
    assert success.all(), list(zip(EASY_GOALS, termination, length, strict=True))
    assert (length < 300).all()


@pytest.mark.parametrize("goal", [(100, -80, 0), (110, -70, 90)])
def test_pid_fails_on_a_slow_steep_dive(fly, goal) -> None:
    success, length, termination = fly("attitude", np.array([goal], float))
    assert not success[0] and length[0] <= 400
    assert termination[0] in ("crash", "extreme_state", None)


@pytest.mark.slow
def test_pid_on_the_benchmark_sample(fly) -> None:
    """300 cells drawn with seed 0 (bench/demonstrators.py): exact figures, as measured once
    (jsbsim 1.3.3): 147 successes (49%), mean length 165.8, 14 crashes; imperfect by design."""
    grid = load_task("attitude").grid
    keys = np.sort(np.random.default_rng(0).choice(grid.size, 300, replace=False))
    success, length, termination = fly("attitude", grid.centers(keys))
    assert int(success.sum()) == 147 and int(length[success].sum()) == 24366
    assert termination.count("crash") == 14 and termination.count("extreme_state") == 0


def test_the_dynamics_do_not_depend_on_the_heading():
    """What relabel's turn to north relies on: the PID's flight toward (250, 10, 45) from north
    is its flight toward (250, 10, 135) from east, turned by 90 degrees."""
    from irpo_data.task.rules import wrap_degrees
    from irpo_train.tasks.attitude import AttitudeEnv, AttitudePID

    def fly(heading: float, goal) -> np.ndarray:
        env, pid = AttitudeEnv(), AttitudePID()
        obs, _ = env.reset(seed=0, options={"goal": goal, "heading": heading})
        out = []
        for _ in range(150):
            obs, _, terminated, _, _ = env.step(pid(obs))
            out.append(obs["achieved_goal"].astype(float))
            if terminated:
                break
        return np.array(out)

    north, east = fly(0.0, (250, 10, 45)), fly(90.0, (250, 10, 135))
    east[:, 2] = wrap_degrees(east[:, 2] - 90)
    assert len(north) == len(east) < 150
    np.testing.assert_allclose(north, east, atol=0.05)
