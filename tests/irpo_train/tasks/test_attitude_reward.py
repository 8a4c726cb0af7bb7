"""The attitude reward and angle as pure functions, at hand-computed states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from irpo_train.tasks.attitude import attitude_reward, velocity_angle, velocity_direction


@pytest.mark.parametrize(
    "a,b,angle",
    [
        ((0, 0), (0, 0), 0.0),
        ((0, 0), (0, 90), 90.0),
        ((0, 0), (0, 180), 180.0),
        ((45, 0), (-45, 0), 90.0),
        ((0, 170), (0, -170), 20.0),      # across the ±180 cut
        ((90, 0), (90, 123), 0.0),        # straight up: the azimuth does not matter
        ((30, 0), (0, 0), 30.0),
        ((0, 0), (0, 1e-4), 1e-4),        # accurate near zero
    ],
)
def test_velocity_angle(a, b, angle) -> None:
    assert velocity_angle(a[0], a[1], b[0], b[1]) == pytest.approx(angle, abs=1e-9)


def test_velocity_direction_is_north_east_down() -> None:
    np.testing.assert_allclose(velocity_direction(0, 0), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(velocity_direction(0, 90), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(velocity_direction(90, 0), [0, 0, -1], atol=1e-15)  # climb: up


@pytest.mark.parametrize(
    "achieved,goal,reward",
    [
        ((200, 0, 0), (200, 0, 0), 0.0),
        ((200, 0, 0), (300, 0, 0), -0.5),                       # |dv| = 100: speed term saturates
        ((100, 0, 0), (300, 0, 0), -0.5),                       # ... and stays there
        ((200, 0, 0), (200, 0, 180), -0.5),                     # opposite direction
        ((200, 0, 0), (200, 0, -180), -0.5),
        ((200, 0, 0), (225, 0, 90), -0.5 * math.sqrt(0.5) - 0.5 * math.sqrt(0.25)),
        ((150, 45, 0), (160, -45, 0), -0.5 * math.sqrt(0.5) - 0.5 * math.sqrt(0.1)),
        ((200, 10, 30), (200, 10, 30), 0.0),
        ((0, 0, 0), (200, 0, 180), -1.0),                       # the worst reward
    ],
)
def test_reward_at_hand_computed_states(achieved, goal, reward) -> None:
    assert attitude_reward(np.array(achieved), np.array(goal)) == pytest.approx(reward, abs=1e-12)


def test_reward_is_vectorised() -> None:
    achieved = np.array([[200, 0, 0], [200, 0, 0]])
    goal = np.array([[200, 0, 0], [300, 0, 0]])
    np.testing.assert_allclose(attitude_reward(achieved, goal), [0.0, -0.5])


angles = st.floats(-90, 90)
azimuths = st.floats(-180, 180)
speeds = st.floats(0, 600)


@given(speeds, angles, azimuths, speeds, angles, azimuths)
def test_reward_bounds_and_symmetry(v, mu, chi, v_g, mu_g, chi_g) -> None:
    r = attitude_reward(np.array([v, mu, chi]), np.array([v_g, mu_g, chi_g]))
    assert -1.0 - 1e-12 <= r <= 0.0
    assert r == pytest.approx(attitude_reward(np.array([v_g, mu_g, chi_g]),
                                              np.array([v, mu, chi])), abs=1e-9)
