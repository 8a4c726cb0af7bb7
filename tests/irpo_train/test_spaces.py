"""flatten_obs is gymnasium's Dict flattening, row by row, for whole batches."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation
from hypothesis import given, settings
from hypothesis import strategies as st

from irpo_data.base.errors import InvalidData
from irpo_train.spaces import check_sorted, flatten_obs

KEYS = ["observation", "desired_goal", "achieved_goal", "extra"]


@settings(max_examples=40, deadline=None)
@given(
    dims=st.lists(st.integers(1, 4), min_size=1, max_size=4),
    n=st.integers(1, 5),
    seed=st.integers(0, 2**16),
)
def test_matches_gymnasium_flatten(dims, n, seed):
    space = spaces.Dict(
        {k: spaces.Box(-1, 1, (d,), np.float32) for k, d in zip(KEYS, dims, strict=False)},
        seed=seed,
    )
    rows = [space.sample() for _ in range(n)]
    batch = {k: np.stack([r[k] for r in rows]) for k in space.spaces}
    flat = flatten_obs(batch)
    assert flat.dtype == np.float32 and flat.shape == (n, sum(dims))
    for i, row in enumerate(rows):
        np.testing.assert_array_equal(flat[i], spaces.flatten(space, row))
        np.testing.assert_array_equal(flatten_obs(row), spaces.flatten(space, row))


def test_order_is_achieved_desired_observation():
    obs = {
        "observation": np.array([3.0]),
        "desired_goal": np.array([2.0]),
        "achieved_goal": np.array([1.0]),
    }
    np.testing.assert_array_equal(flatten_obs(obs), [1.0, 2.0, 3.0])


def test_mismatched_batches_are_refused():
    with pytest.raises(InvalidData, match="lengths"):
        flatten_obs({"a": np.zeros((3, 1)), "b": np.zeros((4, 1))})
    with pytest.raises(InvalidData, match="mix"):
        flatten_obs({"a": np.zeros((3, 1)), "b": np.zeros(1)})


def test_unsorted_dict_space_is_refused():
    unsorted = spaces.Dict(
        OrderedDict(observation=spaces.Box(0, 1, (1,)), achieved_goal=spaces.Box(0, 1, (1,)))
    )
    with pytest.raises(InvalidData, match="not sorted"):
        check_sorted(unsorted)
    check_sorted(
        spaces.Dict(
            {"observation": spaces.Box(0, 1, (1,)), "achieved_goal": spaces.Box(0, 1, (1,))}
        )
    )


def test_flatten_observation_wrapper_agrees():
    from tests.irpo_train.test_evaluate import PointGoalEnv

    env = PointGoalEnv()
    wrapped = FlattenObservation(PointGoalEnv())
    obs, _ = env.reset(seed=3, options={"goal": [0.4]})
    flat, _ = wrapped.reset(seed=3, options={"goal": [0.4]})
    np.testing.assert_array_equal(flatten_obs(obs), flat)
