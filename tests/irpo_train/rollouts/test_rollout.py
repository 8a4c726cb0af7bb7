"""The rollout recorder: goals, seeds, what is kept, what is written, executors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from irpo_data.base.errors import InvalidData
from irpo_data.task.card import load_task
from irpo_train.rollouts.rollout import ActorSpec, record, rollout, run_episode
from irpo_train.task.task import choose_goals
from tests.factories import store_files

PID = ActorSpec("demonstrator", "pid", "demonstrator:pid")
KEYS = "keys:0,5,100,1365,2730,4095"


def test_choose_goals():
    card = load_task("reach")
    assert len(choose_goals(card, "grid")) == 4096
    sample = choose_goals(card, "sample:50", seed=3)
    assert len(set(sample.tolist())) == 50
    np.testing.assert_array_equal(sample, choose_goals(card, "sample:50", seed=3))
    assert choose_goals(card, "keys:1,2").tolist() == [1, 2]
    for bad in ("sample:0", "sample:5000", "keys:4096", "everything"):
        with pytest.raises(InvalidData):
            choose_goals(card, bad)


def test_recorded_episodes_equal_a_hand_run(store):
    from irpo_train.tasks import make_demonstrator, make_env

    version, stats = record(store, "reach", PID, KEYS, seed=7, keep="all")
    assert stats.tried == 6 and len(version) == 6
    env, demo = make_env("reach"), make_demonstrator("reach", "pid")
    card = load_task("reach")
    arrays = version.to_numpy(["action", "obs"])
    start = 0
    for key in (0, 5, 100, 1365, 2730, 4095):
        ep = run_episode(env, demo, card.grid.centers([key])[0].astype(np.float32), 7 + key)
        stop = start + ep.length
        np.testing.assert_array_equal(arrays["action"][start:stop], ep.action)
        np.testing.assert_array_equal(arrays["obs.observation"][start:stop],
                                      ep.obs["observation"][:-1])
        start = stop
    env.close()
    rows = version.episodes().to_pylist()
    assert [r["goal_key"] for r in rows] == [0, 5, 100, 1365, 2730, 4095]
    assert {r["source"] for r in rows} == {"demonstrator:pid"}
    params = version.manifest["op"]["params"]
    assert version.manifest["op"]["kind"] == "rollout" and params["tried"] == 6


def test_keep_successful_only(store):
    version, stats = record(store, "reach", PID, KEYS, keep="successful")
    assert version is None or len(version) == stats.succeeded
    if version is not None:
        assert all(version.episodes().column("success").to_pylist())


def test_two_workers_give_the_same_episodes(store):
    one = rollout("reach", PID, choose_goals(load_task("reach"), KEYS), keep="all", workers=1,
                  chunk=2)
    two = rollout("reach", PID, choose_goals(load_task("reach"), KEYS), keep="all", workers=2,
                  chunk=2)
    assert one.goal_keys == two.goal_keys
    for a, b in zip(one.episodes, two.episodes, strict=True):
        np.testing.assert_array_equal(a.action, b.action)


def test_interrupted_rollout_writes_nothing(store):
    def interrupt(stats):
        raise KeyboardInterrupt

    before = store_files(store)
    with pytest.raises(KeyboardInterrupt):
        record(store, "reach", PID, KEYS, progress=interrupt)
    assert store_files(store) == before


class _Diverging(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.full(2, np.nan if self.t == 3 else 0.0, np.float32)
        return obs, 0.0, False, self.t >= 10, {}


def test_a_diverging_episode_is_dropped():
    assert run_episode(_Diverging(), lambda obs: np.zeros(1, np.float32), None, 0) is None


def test_unknown_task_lists_the_known_ones():
    from irpo_data.base.errors import UnknownTask
    from irpo_train.tasks import make_env

    with pytest.raises(UnknownTask, match="known tasks: .*reach"):
        make_env("nope")


def test_ray_executor_gives_the_same_episodes():
    pytest.importorskip("ray")
    keys = choose_goals(load_task("reach"), "keys:0,5,100")
    local = rollout("reach", PID, keys, keep="all")
    remote = rollout("reach", PID, keys, keep="all", executor="ray", chunk=1)
    import ray

    ray.shutdown()
    assert local.goal_keys == remote.goal_keys
    for a, b in zip(local.episodes, remote.episodes, strict=True):
        np.testing.assert_array_equal(a.action, b.action)


def test_a_policy_whose_spaces_do_not_fit_the_task():
    from irpo_data.base.errors import SchemaMismatch
    from irpo_train.policy.policy_io import build_policy, new_spec
    from irpo_train.rollouts.rollout import check_fits
    from irpo_train.tasks import make_env

    box = gym.spaces.Box(-1, 1, (5,), np.float32)
    policy = build_policy(new_spec(box, gym.spaces.Box(-1, 1, (3,), np.float32),
                                   net_arch=[8], use_sde=False))
    env = make_env("reach")
    try:
        with pytest.raises(SchemaMismatch, match=r"do not fit task 'reach' \(obs 12"):
            check_fits(policy, env, "reach")
    finally:
        env.close()


def test_budget_prefix_pays_while_steps_remain():
    from irpo_train.rollouts.rollout import budget_prefix

    assert budget_prefix([10, 10, 10], 25) == 3  # 20 < 25: the third runs and crosses it
    assert budget_prefix([10, 10, 10], 20) == 2
    assert budget_prefix([10, 10, 10], 1) == 1
    assert budget_prefix([10, 10], 1000) == 2
    assert budget_prefix([], 5) == 0


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_a_step_budget_tries_a_prefix_of_the_goals(workers):
    """The goals tried are the first ones in the order given, as many as the budget pays for,
    and each episode is the one an unbudgeted rollout gives."""
    keys = list(range(0, 4096, 97))[:40]
    full = rollout("reach", PID, keys, keep="all", chunk=4)
    lengths = [e.length for e in full.episodes]
    budget = sum(lengths[:9]) + 1  # pays for ten episodes
    cut = rollout("reach", PID, keys, keep="all", chunk=4, max_steps=budget, workers=workers)
    assert cut.goal_keys == keys[:10]
    assert cut.stats.tried == 10 and cut.stats.steps == sum(lengths[:10])
    for a, b in zip(cut.episodes, full.episodes, strict=False):
        np.testing.assert_array_equal(a.action, b.action)
    kept = rollout("reach", PID, keys, chunk=4, max_steps=budget)
    assert kept.goal_keys == [k for k, e in zip(keys[:10], full.episodes, strict=False)
                              if e.success]


def test_a_budgeted_recording_shuffles_its_goals_and_says_what_it_spent(store):
    from irpo_train.rollouts.rollout import record_evaluated

    v, stats, metrics = record_evaluated(store, "reach", PID, "sample:64", seed=5,
                                         max_steps=300)
    params = v.manifest["op"]["params"]
    assert params["max_steps"] == 300 and params["env_steps"] == stats.steps >= 300
    assert stats.tried < 64 and metrics["episodes"] == stats.tried
    keys = store.sql(f"SELECT goal_key FROM \"{v.name}\".episodes").column(0).to_pylist()
    assert keys != sorted(keys) or len(keys) < 3  # tried in a shuffled order
    with pytest.raises(InvalidData, match="at least 1"):
        record_evaluated(store, "reach", PID, "sample:8", max_steps=0)


def test_a_diverged_goal_inside_the_budget_counts_as_tried(monkeypatch):
    import irpo_train.rollouts.rollout as ro

    keys = list(range(0, 4096, 97))[:12]
    real = ro.run_goals

    def diverge_third(env, actor, card, chunk, seed):
        for key, ep in real(env, actor, card, chunk, seed):
            yield key, (None if key == keys[2] else ep)

    full = rollout("reach", PID, keys, keep="all", chunk=4)
    monkeypatch.setattr(ro, "run_goals", diverge_third)
    lengths = [e.length for e in full.episodes]
    budget = lengths[0] + lengths[1] + lengths[3] + 1  # the diverged third spends nothing
    cut = rollout("reach", PID, keys, keep="all", chunk=4, max_steps=budget)
    assert cut.goal_keys == [keys[0], keys[1], keys[3], keys[4]]
    assert (cut.stats.tried, cut.stats.diverged) == (5, 1)
    assert cut.stats.steps == budget - 1 + lengths[4]


def test_pool_workers_die_with_a_killed_parent(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    pids = tmp_path / "pids"
    script = textwrap.dedent(f"""
        import os, time
        from concurrent.futures import ProcessPoolExecutor
        from irpo_train.rollouts.rollout import die_with_parent
        pool = ProcessPoolExecutor(2, initializer=die_with_parent, initargs=(os.getpid(),))
        workers = [pool.submit(os.getpid).result() for _ in range(4)]
        open({str(pids)!r}, "w").write(" ".join(map(str, set(workers))))
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 60
    while not pids.exists() or not pids.read_text():
        assert time.monotonic() < deadline and parent.poll() is None
        time.sleep(0.1)
    workers = [int(p) for p in pids.read_text().split()]
    parent.send_signal(signal.SIGKILL)  # no finally, no atexit: only the kernel can tell them
    parent.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return not open(f"/proc/{pid}/stat").read().split()[2] == "Z"

    deadline = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in workers)
