"""The attitude env's per-step arithmetic on floats gives the numpy functions' numbers bit for bit:
the angle and the reward (:mod:`irpo_train.tasks.scalar_rules`), the clip of one command
(:func:`irpo_train.tasks.jsbsim_f16.clip`, numpy's clip by scalar bounds) and the observation
built from a reading (numpy's clip by arrays of bounds, which treats ties otherwise)."""

from __future__ import annotations

import numpy as np
import pytest

from irpo_data.task.rules import reward_from_errors, velocity_angle
from irpo_train.tasks.attitude import (
    GOAL_HIGH,
    GOAL_LOW,
    AttitudeEnv,
    raw_observation,
    scale_observation,
)
from irpo_train.tasks.jsbsim_f16 import clip, flight_state
from irpo_train.tasks.scalar_rules import angle_to, goal_direction, reward_of


def same_bits(a: float, b: float) -> bool:
    return np.float64(a).tobytes() == np.float64(b).tobytes()


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_angle_to_is_the_rules_velocity_angle(rng) -> None:
    n = 20_000
    mu, chi = rng.uniform(-90, 90, n), rng.uniform(-180, 180, n)
    mu_g, chi_g = rng.uniform(-90, 90, n), rng.uniform(-180, 180, n)
    # the same, opposite and right-angled directions, the poles and whole degrees
    edges = [(0, 0, 0, 0), (10, 20, 10, 20), (0, 0, 0, 180), (90, 0, -90, 0), (45, -180, 45, 180),
             (-90, 33, -90, -147), (1e-9, 0, 0, 0), (30, 60, -60, -120)]
    columns = np.concatenate([np.stack([mu, chi, mu_g, chi_g], 1), np.array(edges, float)])
    for args in columns.tolist():
        a, b, g1, g2 = args
        want = float(velocity_angle(a, b, np.float64(g1), np.float64(g2)))
        assert same_bits(angle_to(a, b, goal_direction(g1, g2)), want), args


def test_reward_of_is_the_rules_reward(rng) -> None:
    angles = np.concatenate([rng.uniform(0, 180, 5000), [0.0, 180.0, 1e-300]])
    errors = np.concatenate([rng.uniform(-300, 300, 5000), [100.0, -100.0, 0.0]])
    for angle, error in zip(angles.tolist(), errors.tolist(), strict=True):
        want = float(reward_from_errors(angle, np.float64(error)))
        assert same_bits(reward_of(angle, np.float64(error)), want)
        assert same_bits(reward_of(angle, error), want)


CLIPPED = [-2.0, -1.0, -0.0, 0.0, 0.5, 1.0, 3.0, np.inf, -np.inf, np.nan, np.float32(0.7),
           np.float64(-1.5), np.float64(-0.0), 1, True]
BOUNDS = [(-1.0, 1.0), (0.0, 1.0), (-1.0, -0.0), (0.5, 0.5)]


@pytest.mark.parametrize("low, high", BOUNDS)
def test_clip_is_numpys_on_one_number(low, high) -> None:
    for x in CLIPPED:
        assert same_bits(clip(x, low, high), float(np.clip(x, low, high))), x


def test_the_observation_of_a_reading_is_the_arrays_one(rng) -> None:
    """``_obs`` against ``scale_observation(raw_observation(s))`` and the clipped (v, μ, χ),
    the code it replaces, on readings inside and far outside the observation's bounds."""
    env = AttitudeEnv()
    env.goal = np.array([250.0, -30.0, 120.0])
    scale = np.array([180, 90, 180, 400, 90, 180, 10, 30000, 300, 300, 300])
    for _ in range(2000):
        reading = tuple((rng.standard_normal(11) * scale * rng.choice([0.5, 3.0])).tolist())
        s = flight_state(reading)
        obs = env._obs(reading, env.goal.tolist())
        want = scale_observation(raw_observation(s))
        achieved = np.clip([s.v, s.mu, s.chi], GOAL_LOW, GOAL_HIGH).astype(np.float32)
        assert obs["observation"].tobytes() == want.tobytes()
        assert obs["achieved_goal"].tobytes() == achieved.tobytes()
        assert obs["desired_goal"].tobytes() == env.goal.astype(np.float32).tobytes()
    nan, inf = float("nan"), float("inf")
    for edge in [(180.0, 90.0, -180.0, 0.0, -90.0, 180.0, 4 * np.pi, 0.0, 0.0, 0.0, 0.0),
                 (-0.0, -0.0, -0.0, -0.0, -0.0, -0.0, -0.0, -0.0, 0.0, 0.0, 0.0),
                 (nan, inf, -inf, nan, inf, -inf, nan, -inf, nan, nan, nan),
                 (-180.0, -90.0, 180.0, 1000.0, 90.0, -180.0, -4 * np.pi, 40000.0, 0.0, 0.0, 0.0)]:
        s = flight_state(edge)
        obs = env._obs(edge, env.goal.tolist())
        achieved = np.clip([s.v, s.mu, s.chi], GOAL_LOW, GOAL_HIGH).astype(np.float32)
        assert obs["observation"].tobytes() == scale_observation(raw_observation(s)).tobytes()
        assert obs["achieved_goal"].tobytes() == achieved.tobytes()
