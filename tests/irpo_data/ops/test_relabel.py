"""relabel: play data into goal demonstrations, against the rule worked out by hand and a brute
force over every grid cell."""

import numpy as np
import pytest

from irpo_data import Episode
from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.ops.relabel import start_steps
from irpo_data.task.card import load_task
from irpo_data.task.rules import relabel_rule, success_rule, velocity_angle, wrap_degrees
from tests.factories import reach_version, store_files

ATTITUDE = load_task("attitude")
RULE = success_rule(ATTITUDE)


def play_episode(states: list[tuple[float, float, float]]) -> Episode:
    """A free flight through ``states`` (v, mu, chi), level wings, no roll rate, at 5000 m; the
    observation's heading angles psi and chi follow chi."""
    ag = np.array(states, np.float32)
    n = len(states)
    obs = np.zeros((n, 8), np.float32)
    obs[:, 2] = obs[:, 5] = ag[:, 2] / 180.0
    obs[:, 3] = (ag[:, 0] - 200.0) / 100.0
    obs[:, 4] = ag[:, 1] / 90.0
    desired = np.tile(np.array([200.0, 0.0, 0.0], np.float32), (n, 1))
    t = n - 1
    rng = np.random.default_rng(n)
    return Episode(obs={"observation": obs, "achieved_goal": ag, "desired_goal": desired},
                   action=rng.uniform(-1, 1, (t, 4)).astype(np.float32),
                   reward=np.full(t, -1.0), terminated=np.zeros(t, bool),
                   truncated=np.eye(1, t, t - 1, dtype=bool)[0], success=False)


START_30, A, B = (200, 0, 30), (250, 10, 75), (200, -20, 120)
START_M60, E = (200, 0, -60), (240, 0, -40)
FLIGHT = [START_30] * 5 + [A] * 15 + [B] * 15 + [START_M60] * 10 + [E] * 16


def cell(goal) -> int:
    return int(ATTITUDE.grid.goal_key(np.array([goal], float))[0])


@pytest.fixture
def play(store):
    return store.ingest([play_episode(FLIGHT)], task="attitude", op="play",
                        source="play:test", name="play")


def test_starts_are_the_last_step_of_each_run_of_start_states():
    ep = play_episode(FLIGHT)
    assert start_steps(ep.obs, relabel_rule(ATTITUDE), 10).tolist() == [4, 44]


def test_relabel_yields_exactly_the_cells_the_flight_holds(store, play):
    """By hand. From step 4 (heading 30, turned by -30): A = (250, 10, 45) is held from state 5,
    so the first full window ends at action 13 (length 10); B = (200, -20, 90) from state 20:
    a window may not hold an A state (its angle alone is ~52 deg / 10 > 3), so t = 28 (25);
    the level flight at -60 is D = (200, 0, -90) from state 35: t = 43 (40); E turned is
    (240, 0, -70) from state 45, 20 deg and 40 m/s from D, so a window may hold one D state
    (mean errors 2 deg, 4 m/s) but not two (4 deg): t = 52 (49). From step 44 (heading -60,
    turned by +60): E is C = (240, 0, 20), t = 53 (10)."""
    v, report = store.relabel("play")
    want = {cell((250, 10, 45)): (4, 10), cell((200, -20, 90)): (4, 25),
            cell((200, 0, -90)): (4, 40), cell((240, 0, -70)): (4, 49),
            cell((240, 0, 20)): (44, 10)}
    eps = v.episodes()
    got = {k: (m["start_step"], n) for k, m, n in zip(
        eps.column("goal_key").to_pylist(), v.episode_meta(), eps.column("length").to_pylist(),
        strict=True)}
    assert got == want
    assert (report.starts, report.demos, report.play_steps) == (2, 5, len(FLIGHT) - 1)
    assert report.demos_per_hour == pytest.approx(5 / ((len(FLIGHT) - 1) * 0.1 / 3600))


def test_a_demo_is_the_segment_turned_toward_its_cell(store, play):
    v, _ = store.relabel("play", name="relabelled")
    flight = next(play.iter_episodes())
    key = cell((240, 0, 20))
    i = v.episodes().column("goal_key").to_pylist().index(key)
    demo = list(v.iter_episodes())[i]
    s, n = 44, 10
    goal = ATTITUDE.grid.centers(np.array([key]))[0]
    np.testing.assert_array_equal(demo.action, flight.action[s : s + n])
    np.testing.assert_allclose(demo.obs["desired_goal"], np.tile(goal, (n + 1, 1)))
    turned = flight.obs["achieved_goal"][s : s + n + 1].astype(float)
    turned[:, 2] = wrap_degrees(turned[:, 2] + 60)
    np.testing.assert_allclose(demo.obs["achieved_goal"], turned, atol=1e-4)
    np.testing.assert_allclose(demo.obs["observation"][:, [2, 5]] * 180,
                               np.stack([turned[:, 2]] * 2, 1), atol=1e-3)
    np.testing.assert_allclose(demo.reward, RULE.reward(turned[1:], goal), rtol=1e-6)
    assert demo.terminated.tolist() == [False] * (n - 1) + [True] and demo.success
    assert v.parents == [play.id]
    src = store.sql("SELECT DISTINCT source FROM relabelled.episodes").column(0).to_pylist()
    assert src == [f"relabel:{play.id}"]
    stats = store.stats(v)
    assert stats["demos_per_hour_of_play"] == pytest.approx(v.manifest["op"]["params"]
                                                            ["demos_per_hour"])
    assert stats["play_hours"] == pytest.approx((len(FLIGHT) - 1) * 0.1 / 3600)


def brute_force(states: np.ndarray, start: int) -> dict[int, int]:
    """Every grid cell against every window from ``start``: cell -> first end t (from 0)."""
    grid = ATTITUDE.grid
    centers = grid.centers()
    turn = wrap_degrees(0.0 - states[start, 2])
    piece = states[start:].astype(float)
    piece[:, 2] = wrap_degrees(piece[:, 2] + turn)
    out: dict[int, int] = {}
    for t in range(RULE.window - 1, len(piece) - 1):
        win = piece[t - RULE.window + 2 : t + 2]
        speed = np.abs(win[:, None, 0] - centers[None, :, 0]).mean(0)
        ok = np.flatnonzero(speed < RULE.speed_tolerance)
        angle = velocity_angle(win[:, None, 1], win[:, None, 2], centers[None, ok, 1],
                               centers[None, ok, 2]).mean(0)
        for key in ok[angle < RULE.angle_tolerance].tolist():
            out.setdefault(key, t)
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_relabel_equals_the_rule_checked_on_every_cell(store, seed):
    """A random slow flight (one start): the demos are exactly the brute force's cells, each
    with its first-reach length."""
    rng = np.random.default_rng(seed)
    n = 60
    v = 200 + np.cumsum(rng.normal(0, 2.0, n))
    mu = np.clip(np.cumsum(rng.normal(0, 1.0, n)), -80, 80)
    chi = 100 + np.cumsum(rng.normal(0, 1.5, n))
    mu = np.where(mu >= 0, 1, -1) * np.maximum(np.abs(mu), 1.5)  # never level again …
    v[:3], mu[:3] = 200.0, 0.0  # … after the start, which it leaves at step 3
    states = np.stack([v, mu, wrap_degrees(chi)], 1)
    play = store.ingest([play_episode([tuple(s) for s in states])], task="attitude",
                        op="play", source="play:test")
    version, report = store.relabel(play)
    assert report.starts == 1
    want = brute_force(states.astype(np.float32), 2)
    assert want, "the random flight should reach some cell"
    eps = version.episodes()
    got = dict(zip(eps.column("goal_key").to_pylist(),
                   (x - 1 for x in eps.column("length").to_pylist()), strict=True))
    assert got == want


def test_relabel_refuses_a_task_without_a_success_rule(store):
    v = reach_version(store, [(1, 10)])
    before = store_files(store)
    with pytest.raises(InvalidData, match="no success rule"):
        store.relabel(v)
    assert store_files(store) == before


def test_relabel_refuses_steps_without_achieved_goals(store):
    ep = play_episode(FLIGHT)
    ep.obs.pop("achieved_goal")
    v = store.ingest([ep], task="attitude", op="play", source="play:test")
    before = store_files(store)
    with pytest.raises(SchemaMismatch, match="achieved_goal"):
        store.relabel(v)
    assert store_files(store) == before


def test_relabel_refuses_another_task(store, play):
    with pytest.raises(SchemaMismatch, match="not 'reach'"):
        store.relabel(play, task="reach")


def test_a_flight_that_never_starts_writes_nothing(store):
    v = store.ingest([play_episode([A] * 30)], task="attitude", op="play", source="play:test")
    before = store_files(store)
    version, report = store.relabel(v)
    assert version is None and report.starts == 0
    assert store_files(store) == before


def test_a_start_rule_field_the_steps_lack_is_refused(store):
    ep = play_episode(FLIGHT)
    ep.obs["observation"] = ep.obs["observation"][:, :5]  # no roll rate, no altitude
    v = store.ingest([ep], task="attitude", op="play", source="play:test")
    before = store_files(store)
    with pytest.raises(SchemaMismatch, match=r"obs.observation\[6\]"):
        store.relabel(v)
    assert store_files(store) == before


def test_relabel_needs_neither_torch_nor_a_simulator(tmp_path):
    """The data layer alone, with torch, JSBSim, Gymnasium and irpo_train unimportable."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import sys
        for m in ("torch", "jsbsim", "gymnasium", "irpo_train", "stable_baselines3"):
            sys.modules[m] = None
        import irpo_data
        from tests.irpo_data.ops.test_relabel import FLIGHT, play_episode
        store = irpo_data.init_store({str(tmp_path / "s")!r})
        v = store.ingest([play_episode(FLIGHT)], task="attitude", op="play", source="play:t")
        out, report = store.relabel(v)
        print(len(out), report.starts)
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["5", "2"]


def test_no_segment_ends_on_the_step_a_flight_crashed(store):
    """The window that first holds cell A ends on the flight's last step; that step terminated
    (a crash), so the env would not have called it a success."""
    ep = play_episode([START_30] * 5 + [A] * 10)
    v, _ = store.relabel(store.ingest([ep], task="attitude", op="play", source="play:test"))
    assert len(v) == 1  # A, reached on the last step
    ep.terminated[-1] = True
    crashed = store.ingest([ep], task="attitude", op="play", source="play:test")
    assert store.relabel(crashed)[0] is None


def test_first_hold_is_the_first_run_long_enough():
    from irpo_data.ops.relabel import first_hold

    assert first_hold([3, 4, 5, 9, 10, 11, 12], 3) == 9
    assert first_hold([3, 4, 5, 6], 3) == 3
    assert first_hold([3, 5, 7], 0) == 3
    assert first_hold([3, 4, 6, 7], 2) is None


def test_with_holds_a_start_demonstrates_only_its_first_held_cells():
    """The flight holds A for 30 states, passing through P = (230, 10, 75) for 12 states on the
    way; from the first start (heading 30), P is reached first but held for fewer than 11
    windows (it holds while a window has at most 4 A states), so with
    a hold of 10 only A (turned: (250, 10, 45)) is demonstrated, ending at its first reach."""
    import dataclasses

    from irpo_data.ops.relabel import find_segments

    passing = (230, 10, 75)
    ep = play_episode([START_30] * 5 + [passing] * 12 + [A] * 30)
    rule = relabel_rule(ATTITUDE)
    every = {s.goal_key: s.length for s in find_segments(ep.obs, 0, ATTITUDE, RULE, rule)[1]}
    held = find_segments(ep.obs, 0, ATTITUDE, RULE, dataclasses.replace(rule, hold_steps=10))
    assert set(every) == {cell((230, 10, 45)), cell((250, 10, 45))}
    assert {s.goal_key: s.length for s in held[1]} == {cell((250, 10, 45)):
                                                      every[cell((250, 10, 45))]}


@pytest.mark.parametrize("op", ["demos", "rollout", "boost", "relabel"])
def test_relabel_refuses_goal_demonstrations(store, op):
    from irpo_data.ops.relabel import relabel

    v = store.ingest([play_episode(FLIGHT)], task="attitude", op=op, source="test")
    with pytest.raises(InvalidData, match=f"is goal demonstrations \\(made by {op}\\), not play"):
        relabel(store, v.id)


def test_two_relabels_whose_rules_differ_are_two_versions(store, play, tmp_path, monkeypatch):
    import shutil

    from irpo_data.task.card import cards_dir

    first, _ = store.relabel(play, name="held0")
    cards = tmp_path / "cards"
    shutil.copytree(cards_dir(), cards)
    text = (cards / "attitude.toml").read_text()
    assert "hold_steps = 0 " in text
    (cards / "attitude.toml").write_text(text.replace("hold_steps = 0 ", "hold_steps = 1 "))
    monkeypatch.setenv("IRPO_TASKS", str(cards))
    second, _ = store.relabel(play, name="held1")
    rules = [v.manifest["op"]["params"]["relabel_rule"] for v in (first, second)]
    assert [r["hold_steps"] for r in rules] == [0, 1]
    assert {"heading_axis", "start_heading", "step_seconds"} <= set(rules[0])
    assert first.id != second.id
