"""The attitude task's angle and reward of one state, as :mod:`irpo_data.task.rules` computes
them, bit for bit, at a fraction of numpy's cost on single numbers.

The env computes both once per step on scalars, where numpy spends microseconds per call on
dispatch. These functions make the same floating-point operations in the same order: products,
sums and square roots are exact IEEE operations in Python as in numpy; degrees and radians are
one product by the same constant; ``x ** 2`` on floats calls the C library's ``pow`` as numpy
does on a scalar (``x * x`` can differ from it in the last bit); cosine, sine and ``atan2``, whose
implementation numpy chooses by CPU (Highway or SVML kernels where it has them, else the C
library), stay numpy's, called on the same scalars. A test checks both functions against the
rules' on random states.
"""

from __future__ import annotations

import math

import numpy as np

from irpo_data.task.rules import direction_components

Direction = tuple[float, float, float]


def goal_direction(mu_g: float, chi_g: float) -> Direction:
    """(north, east, down) of a goal's flight-path angle and azimuth (deg), as
    :func:`~irpo_data.task.rules.direction_components` gives them."""
    return tuple(float(x) for x in direction_components(mu_g, chi_g))


def angle_to(mu: float, chi: float, goal: Direction) -> float:
    """:func:`~irpo_data.task.rules.velocity_angle` (deg) between the direction (μ, χ) (deg)
    and a goal direction from :func:`goal_direction`."""
    mu, chi = math.radians(mu), math.radians(chi)
    cos_mu = float(np.cos(mu))
    n, e, d = cos_mu * float(np.cos(chi)), cos_mu * float(np.sin(chi)), -float(np.sin(mu))
    n_g, e_g, d_g = goal
    cross = math.sqrt((e * d_g - d * e_g) ** 2 + (d * n_g - n * d_g) ** 2
                      + (n * e_g - e * n_g) ** 2)
    return math.degrees(float(np.arctan2(cross, n * n_g + e * e_g + d * d_g)))


def reward_of(angle: float, speed_error: float) -> float:
    """:func:`~irpo_data.task.rules.reward_from_errors` of one angle (deg) and speed error (m/s):
    ``-0.5 (angle/180)^0.5 - 0.5 min(|Δv|/100, 1)^0.5``."""
    return (-0.5 * math.sqrt(angle / 180.0)
            - 0.5 * math.sqrt(min(abs(speed_error) / 100.0, 1.0)))

