"""evaluate_policy(): one deterministic episode per goal of a stored policy, fed the flattened
observation; a task without success; what is kept in the store; the summary's figures."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from irpo_data.base.errors import InvalidData, PolicyNotFound
from irpo_data.task.card import use_card_file
from irpo_train.loop.train import evaluate_policy, evaluate_policy_folder, record_demos
from irpo_train.policy.policy_io import META_FILE, WEIGHTS_FILE, build_policy, new_spec, save_policy
from irpo_train.tasks.card_code import trust_card_code

POINT = Path(__file__).resolve().parents[2] / "cards" / "point.toml"


def _stored(store, tmp_path, policy, task: str):
    """``policy`` saved and committed to ``store`` as a policy of ``task``."""
    folder = save_policy(policy, tmp_path / "saved")
    staged = store.policies.staging()
    for name in (WEIGHTS_FILE, META_FILE):
        shutil.copy(folder / name, staged / name)
    return store.policies.commit(staged, {"algo": "bc", "task": task}, "pol")


@pytest.fixture
def point(store, tmp_path):
    """The test card's point task, and a stored linear policy that is its demonstrator, the P
    controller clip(2 · (desired_goal − achieved_goal)), on the flattened observation
    (achieved_goal, desired_goal, observation: the keys sorted)."""
    use_card_file(POINT)
    trust_card_code()
    box = spaces.Box(-np.inf, np.inf, (9,), np.float32)
    policy = build_policy(new_spec(box, spaces.Box(-1, 1, (3,), np.float32), net_arch=[],
                                   use_sde=False))
    with th.no_grad():
        eye = th.eye(3)
        policy.action_net.weight.copy_(th.cat([-2 * eye, 2 * eye, 0 * eye], dim=1))
        policy.action_net.bias.zero_()
    return _stored(store, tmp_path, policy, "point")


def test_a_stored_policy_scores_as_the_controller_it_computes(store, point):
    result = evaluate_policy(store, point.id, goals="grid", seed=3)
    demos, stats = record_demos(store, "point", "pid", "grid", seed=3, keep="all")
    rows = demos.episodes().to_pylist()
    assert result["episodes"] == result["tried"] == len(rows) == 27  # one per cell
    assert result["success_rate"] == pytest.approx(np.mean([r["success"] for r in rows]))
    assert result["length_mean"] == pytest.approx(np.mean([r["length"] for r in rows]))
    assert result["return_mean"] == pytest.approx(np.mean([r["return"] for r in rows]))
    lengths = [r["length"] for r in rows]
    assert result["length_std"] == pytest.approx(np.std(lengths)) and np.std(lengths) > 0
    assert (result["policy"], result["task"], result["goals"]) == (point.id, "point", "grid")


def test_an_evaluation_is_kept_and_a_second_one_repeats_it(store, point):
    first = evaluate_policy(store, point.id, goals="sample:5", seed=1)
    again = evaluate_policy(store, point.id, goals="sample:5", seed=1)
    other = evaluate_policy(store, point.id, goals="sample:5", seed=2)
    assert first == again and other["goals"] == "sample:5"
    kept = [e for e in store.evals() if e["policy"] == point.id]
    assert sorted((e["goals"], e["seed"]) for e in kept) == [("sample:5", 1), ("sample:5", 2)]
    same = next(e for e in kept if e["seed"] == 1)  # named by its content: kept once
    assert same["metrics"]["length_mean"] == first["length_mean"]


def test_a_policy_folder_out_of_the_store_scores_as_the_stored_policy(store, point):
    assert (evaluate_policy_folder(point.folder, "grid", seed=3)
            == evaluate_policy(store, point.id, goals="grid", seed=3))


def test_a_task_without_success_has_its_return_and_length(store, tmp_path):
    th.manual_seed(0)
    box = spaces.Box(-np.inf, np.inf, (11,), np.float32)
    policy = build_policy(new_spec(box, spaces.Box(-1, 1, (3,), np.float32), net_arch=[8],
                                   use_sde=True))
    record = _stored(store, tmp_path, policy, "hopper")
    result = evaluate_policy(store, record.id)
    assert result["goals"] == "sample:10" and result["episodes"] == 10
    assert result["success_rate"] is None and result["failure_rate"] is None
    assert np.isfinite(result["return_mean"]) and result["length_mean"] > 0
    assert evaluate_policy(store, record.id) == result  # deterministic actions, seeded resets


@pytest.mark.parametrize("goals", ["sample:0", "keys:99", "everything"])
def test_bad_goals_raise_invalid_data_and_keep_nothing(store, point, goals):
    with pytest.raises(InvalidData):
        evaluate_policy(store, point.id, goals=goals)
    assert store.evals() == []


def test_an_unknown_policy_is_refused(store):
    with pytest.raises(PolicyNotFound):
        evaluate_policy(store, "nosuchpolicy")


def test_the_summary_tells_failures_from_time_limits():
    from irpo_data import Episode
    from irpo_train.rollouts.metrics import summarise

    def episode(steps: int, terminated: bool, success: bool | None) -> Episode:
        ends = np.zeros(steps, bool)
        ends[-1] = terminated
        return Episode(obs=np.zeros((steps + 1, 2), np.float32),
                       action=np.zeros((steps, 1), np.float32), reward=-np.ones(steps),
                       terminated=ends, truncated=~ends & (np.arange(steps) == steps - 1),
                       success=success)

    ran = [episode(3, True, True), episode(5, True, False), episode(9, False, False)]
    summary = summarise(ran, tried=4)  # one more was tried and dropped
    assert (summary["success_rate"], summary["failure_rate"]) == (0.25, 0.25)
    assert summary["length_mean"] == np.mean([3, 5, 9]) and summary["tried"] == 4
    silent = summarise([episode(4, True, None)])
    assert silent["success_rate"] is None and silent["failure_rate"] is None
