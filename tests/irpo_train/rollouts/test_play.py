"""The scripted play actor (a stand-in for human play) and its recordings."""

import numpy as np
import pytest

from irpo_data.base.errors import InvalidData
from irpo_train.rollouts.rollout import play, record_play
from irpo_train.tasks.attitude import AGENT_HZ, AttitudePlay, PlayScript
from tests.factories import store_files


def test_play_flies_the_seconds_asked_for_and_is_seeded():
    a = play("attitude", 2, 12.0, seed=3)
    b = play("attitude", 2, 12.0, seed=3)
    assert [e.length for e in a.episodes] == [12 * AGENT_HZ] * 2
    for x, y in zip(a.episodes, b.episodes, strict=True):
        np.testing.assert_array_equal(x.action, y.action)
    assert not np.array_equal(a.episodes[0].action, a.episodes[1].action)  # seed + i
    assert all(not e.success and not e.terminated.any() for e in a.episodes)


def test_play_commands_change_and_stay_in_range():
    actor = AttitudePlay(seed=0, script=PlayScript(hold=(1.0, 2.0), approach_timeout=1.0))
    env = actor.make_env()
    obs, _ = env.reset(seed=0, options={"goal": actor.start_goal})
    for _ in range(200):
        obs, *_ = env.step(actor(obs))
    assert len(actor.commands) >= 100 / AGENT_HZ
    v, mu, _ = np.array(actor.commands).T
    assert ((v == 200) | ((v >= 130) & (v <= 290))).all() and (np.abs(mu) <= 35).all()


def test_a_recording_has_lineage_free_source_and_no_goal(store):
    v, stats = record_play(store, "attitude", 2, 5.0, name="play")
    assert len(v) == 2 and stats.steps == 100 and v.parents == []
    assert store.sql("SELECT DISTINCT source FROM play.episodes").column(0).to_pylist() == [
        "play:AttitudePlay"]


@pytest.mark.parametrize("episodes, seconds", [(0, 10.0), (-1, 10.0), (2, 0.0), (2, -5.0),
                                               (2, float("nan")), (2, float("inf"))])
def test_play_refuses_no_episodes_or_no_seconds(store, episodes, seconds):
    before = store_files(store)
    with pytest.raises(InvalidData, match="--episodes >= 1 and --seconds > 0"):
        record_play(store, "attitude", episodes, seconds)
    assert store_files(store) == before


def test_a_task_without_a_play_actor_is_refused(store):
    with pytest.raises(InvalidData, match="no play actor"):
        record_play(store, "reach", 1, 1.0)


@pytest.mark.parametrize("episodes, seconds", [(10**9, 10.0), (1, 1e12)])
def test_play_refuses_absurd_sizes_before_flying(store, episodes, seconds):
    with pytest.raises(InvalidData, match="at most"):
        record_play(store, "attitude", episodes, seconds)


def test_a_seeded_flight_holds_each_reached_command_for_its_drawn_time_within_the_rule():
    from irpo_data.task.rules import velocity_angle
    from irpo_train.tasks.attitude import (
        LOST_HOLD_STEPS,
        SUCCESS_ANGLE,
        SUCCESS_SPEED_ERROR,
        SUCCESS_WINDOW,
    )

    script = PlayScript()
    actor = AttitudePlay(seed=1, script=script)
    env = actor.make_env()
    obs, _ = env.reset(seed=1, options={"goal": actor.start_goal})
    achieved = [obs["achieved_goal"]]
    for _ in range(3000):  # 300 s
        obs, _, terminated, _, _ = env.step(actor(obs))
        achieved.append(obs["achieved_goal"])
        assert not terminated
    env.close()
    achieved = np.array(achieved, np.float64)

    def within(t: int, hold) -> bool:
        """The card's rule on the second before step t, toward the hold's command, counted from
        the step after the command was chosen (recomputed here from the env's achieved goals)."""
        lo = t - SUCCESS_WINDOW + 1
        if lo <= hold.chosen:
            return False
        v, mu, chi = achieved[lo:t + 1].T
        command = hold.command
        dv = np.abs(v - command[0]).mean()
        angle = velocity_angle(mu, chi, command[1], command[2]).mean()
        return bool(dv < SUCCESS_SPEED_ERROR and angle < SUCCESS_ANGLE)

    held = [h for h in actor.holds if h.reached is not None and h.released is not None
            and not h.lost]
    assert len(held) >= 3
    for hold in held:
        low, high = script.hold
        assert low * AGENT_HZ - 1 <= hold.hold_steps <= high * AGENT_HZ + 1  # seconds, drawn
        assert hold.released - hold.reached + 1 == hold.hold_steps  # held for its drawn time
        assert within(hold.reached, hold) and not any(
            within(t, hold) for t in range(hold.chosen + 1, hold.reached))  # first reached there
        out = 0
        for t in range(hold.reached, hold.released + 1):  # never out of the rule for long
            out = 0 if within(t, hold) else out + 1
            assert out <= LOST_HOLD_STEPS
    steps_held = sum(h.released - h.reached + 1 for h in held)
    assert steps_held >= 0.15 * len(achieved)  # a good part of the flight is holding
