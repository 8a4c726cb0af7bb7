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
from irpo_train.policy.spaces import check_sorted, flatten_obs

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
    from tests.cards.point_env import PointEnv

    env = PointEnv()
    wrapped = FlattenObservation(PointEnv())
    obs, _ = env.reset(seed=3, options={"goal": [0.4, -0.2, 0.1]})
    flat, _ = wrapped.reset(seed=3, options={"goal": [0.4, -0.2, 0.1]})
    np.testing.assert_array_equal(flatten_obs(obs), flat)


# -- spaces the trainers refuse, in one line --------------------------------------------------

BOX = spaces.Box(-1, 1, (2,), np.float32)
UNTRAINABLE = {  # (observation space, action space): each with one space the trainers refuse
    "discrete-action": (BOX, spaces.Discrete(3)),
    "multidiscrete-action": (BOX, spaces.MultiDiscrete([3, 2])),
    "multibinary-action": (BOX, spaces.MultiBinary(4)),
    "text-action": (BOX, spaces.Text(6, charset="01")),
    "dict-action": (BOX, spaces.Dict({"a": BOX, "b": BOX})),
    "tuple-action": (BOX, spaces.Tuple((BOX, BOX))),
    "image-action": (BOX, spaces.Box(0, 255, (32, 32), np.uint8)),
    "discrete-obs": (spaces.Discrete(5), BOX),
    "multidiscrete-obs": (spaces.MultiDiscrete([4, 2]), BOX),
    "multibinary-obs": (spaces.MultiBinary(3), BOX),
    "text-obs": (spaces.Text(8), BOX),
    "tuple-obs": (spaces.Tuple((BOX, BOX)), BOX),
    "nested-dict-obs": (spaces.Dict({"a": BOX, "n": spaces.Dict({"b": BOX})}), BOX),
    "image-obs": (spaces.Box(0, 255, (32, 32, 3), np.uint8), BOX),
}
TRAINABLE_BY_PPO = {"image-obs"}  # an image Box is a Box for PPO; its JPEG frames are not for BC


@pytest.mark.parametrize("case", sorted(set(UNTRAINABLE) - TRAINABLE_BY_PPO))
def test_ppo_refuses_each_space_it_cannot_train_on(case):
    from irpo_train.policy.spaces import check_trainable

    obs_space, act_space = UNTRAINABLE[case]
    with pytest.raises(InvalidData) as e:
        check_trainable(obs_space, act_space, "task 'x'")
    assert "\n" not in str(e.value) and "task 'x' has" in str(e.value)


def test_ppo_takes_box_and_dict_of_box_observations_with_float_box_actions():
    from irpo_train.policy.spaces import check_trainable

    check_trainable(BOX, BOX, "task 'x'")
    check_trainable(spaces.Dict({"a": BOX, "b": spaces.Box(0, 255, (3,), np.uint8)}), BOX, "x")


@pytest.mark.parametrize("case", sorted(UNTRAINABLE))
def test_bc_refuses_each_space_it_cannot_train_on_in_one_line(store, tmp_path, monkeypatch,
                                                               case):
    import warnings

    import minari
    from typer.testing import CliRunner

    from irpo_cli.app import app
    from irpo_data.interop.minari import import_minari
    from tests.irpo_data.test_minari_conformance import Env, buffers

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    obs_space, act_space = UNTRAINABLE[case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            f"refused/{case}-v0", buffers(Env(case, obs_space, act_space, lengths=(3, 2))),
            observation_space=obs_space, action_space=act_space, data_format="hdf5")
    version = import_minari(store, f"refused/{case}-v0")
    result = CliRunner().invoke(app, ["train", "bc", "--dataset", version.id,
                                      "--store", str(store.root)])
    lines = [x for x in result.output.splitlines() if x.strip()]
    assert result.exit_code != 0 and "Traceback" not in result.output, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert "the trainers here train" in lines[0], lines
