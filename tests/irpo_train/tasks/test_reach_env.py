"""irpo/Reach-v0 and its P-controller demonstrator (paper App. C.2)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from irpo_data.base.errors import InvalidData
from irpo_data.task.card import load_task
from irpo_train.tasks import make_demonstrator, make_env
from irpo_train.tasks.reach import ReachEnv, ReachP

PAPER_SUCCESSES, PAPER_MEAN_LENGTH = 2621, 43.03  # App. C.2.3, over the 4096-cell grid

# Measured here once (panda-gym 3.0.7, pybullet 3.2.7) and pinned: the runs are deterministic.
SAMPLE_SUCCESSES, SAMPLE_LENGTH_SUM = 159, 6888    # mean length 43.32
FULL_SUCCESSES, FULL_LENGTH_SUM = 2621, 112776     # mean length 43.0279


@pytest.fixture(scope="module")
def env():
    env = make_env("reach")
    yield env
    env.close()


@pytest.mark.filterwarnings("ignore:.*not having a spec")
def test_check_env() -> None:
    direct = ReachEnv()
    check_env(direct)  # renders rgb_array offscreen
    direct.close()
    made = make_env("reach")
    # the spec's other render mode, "human", opens a window: not on a machine without a display
    check_env(made.unwrapped, skip_render_check=True)
    made.close()


def test_env_is_the_papers_configuration(env) -> None:
    task = env.unwrapped.task
    assert task.distance_threshold == 0.01
    assert task.reward_type == "sparse"
    assert env.spec.max_episode_steps == 50
    assert env.action_space.shape == (3,)


def test_grid_centres_are_panda_gyms_goal_box(env) -> None:
    """The grid's cell centres span exactly the box panda-gym samples goals from."""
    task = env.unwrapped.task
    centres = load_task("reach").grid.centers()
    np.testing.assert_allclose(centres.min(0), [-0.15, -0.15, 0.0], atol=1e-12)
    np.testing.assert_allclose(centres.max(0), [0.15, 0.15, 0.30], atol=1e-12)
    np.testing.assert_allclose(task.goal_range_low, [-0.15, -0.15, 0.0])
    np.testing.assert_allclose(task.goal_range_high, [0.15, 0.15, 0.30])


def test_reset_to_a_given_goal(env) -> None:
    goal = np.array([0.05, -0.11, 0.24])
    obs, info = env.reset(seed=1, options={"goal": goal})
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert all(v.dtype == np.float32 for v in obs.values())
    assert obs["observation"].shape == (6,)
    np.testing.assert_array_equal(obs["desired_goal"], goal.astype(np.float32))
    np.testing.assert_array_equal(env.unwrapped.task.get_goal(), goal)
    assert info == {"is_success": False}
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    np.testing.assert_array_equal(obs["desired_goal"], goal.astype(np.float32))
    assert reward == -1.0 and not terminated and not truncated
    assert info["is_success"] is False


def test_reset_without_goal_samples_in_the_box_deterministically(env) -> None:
    a = env.reset(seed=7)[0]["desired_goal"]
    b = env.reset(seed=7)[0]["desired_goal"]
    c = env.reset()[0]["desired_goal"]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(c >= [-0.15, -0.15, 0.0]) and np.all(c <= [0.15, 0.15, 0.3])


def test_bad_goal_is_refused(env) -> None:
    with pytest.raises(InvalidData):
        env.reset(options={"goal": [0.1, 0.2]})
    with pytest.raises(InvalidData):
        env.reset(options={"goal": [0.1, np.nan, 0.1]})


def test_success_terminates_with_reward_zero(env) -> None:
    """A goal right next to the start is reached within a few steps; that step says so."""
    obs, _ = env.reset(seed=0)
    start = obs["achieved_goal"].astype(np.float64)
    obs, _ = env.reset(seed=0, options={"goal": start + [0.02, 0.0, 0.0]})
    pilot = ReachP()
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(pilot(obs))
        steps += 1
    assert terminated and info["is_success"] is True and reward == 0.0
    d = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
    assert d < 0.01 and steps < 50


def test_time_limit_truncates_at_50(env) -> None:
    env.reset(seed=0, options={"goal": [0.15, 0.15, 0.0]})
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        steps += 1
        assert not terminated
    assert steps == 50 and info["is_success"] is False


def test_demonstrator_is_eq9() -> None:
    pilot = make_demonstrator("reach")
    obs = {"desired_goal": np.array([0.1, 0.0, 2.0], np.float32),
           "achieved_goal": np.array([0.0, 0.2, 0.0], np.float32)}
    np.testing.assert_allclose(pilot(obs), [0.15, -0.3, 1.0], rtol=1e-6)


@pytest.mark.slow  # half a minute of PyBullet; the demonstrator's smaller checks run in CI
def test_demonstrator_on_a_fixed_sample(fly) -> None:
    """256 cells drawn with seed 0: exact counts, as measured once."""
    grid = load_task("reach").grid
    keys = np.sort(np.random.default_rng(0).choice(grid.size, 256, replace=False))
    success, length, _ = fly("reach", grid.centers(keys))
    assert (int(success.sum()), int(length[success].sum())) == (SAMPLE_SUCCESSES,
                                                                 SAMPLE_LENGTH_SUM)


@pytest.mark.slow
def test_demonstrator_on_the_full_grid_matches_the_paper(fly) -> None:
    """Paper App. C.2.3: 2621 of 4096 goals, mean length 43.03 (~4 min)."""
    success, length, _ = fly("reach", load_task("reach").grid.centers())
    n, mean_length = int(success.sum()), float(length[success].mean())
    assert (n, int(length[success].sum())) == (FULL_SUCCESSES, FULL_LENGTH_SUM)
    assert abs(n - PAPER_SUCCESSES) <= 0.01 * PAPER_SUCCESSES
    assert abs(mean_length - PAPER_MEAN_LENGTH) <= 0.05


def test_an_episode_does_not_depend_on_the_episodes_before_it() -> None:
    """Goal (0.03, -0.15, 0) drives the hand into the table. Before every reset restored one
    start state and PyBullet sorted its contact pairs, this episode came out 3e-4 m different
    after goal 2303's episode than in a fresh env (so 1 and 2 workers recorded different data)."""
    grid = load_task("reach").grid
    g, before = grid.centers([2304])[0], grid.centers([2303, 0])

    def episode(previous) -> np.ndarray:
        env, pilot = make_env("reach"), ReachP()
        for goal in previous:
            obs, _ = env.reset(seed=1, options={"goal": goal})
            for _ in range(50):
                obs, _, terminated, truncated, _ = env.step(pilot(obs))
                if terminated or truncated:
                    break
        obs, _ = env.reset(seed=2304, options={"goal": g})
        trace = [obs["observation"]]
        for _ in range(50):
            obs, _, terminated, truncated, _ = env.step(pilot(obs))
            trace.append(obs["observation"])
            if terminated or truncated:
                break
        env.close()
        return np.array(trace)

    fresh = episode([])
    for previous in ([before[0]], list(before)):
        np.testing.assert_array_equal(episode(previous), fresh)
