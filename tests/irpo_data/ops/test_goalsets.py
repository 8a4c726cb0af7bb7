"""uncovered:VERSION and worst:N:VERSION equal the same sets computed in SQL by hand."""

import numpy as np
import pytest

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.ops.goalsets import goal_set_keys
from irpo_data.task.card import load_task
from tests.factories import flat_episode, reach_version, store_files

REACH = load_task("reach")


@pytest.fixture
def demos(store):
    return reach_version(store, [(1, 40), (2, 30), (2, 12), (7, 25), (9, 5), (11, 33)])


def test_uncovered_is_the_grid_minus_the_covered_cells(store, demos):
    got = goal_set_keys(store, REACH, f"uncovered:{demos.name}")
    covered = store.sql("SELECT DISTINCT goal_key FROM v1.episodes").column(0).to_pylist()
    by_hand = store.sql(f"SELECT range AS k FROM range(4096) WHERE k NOT IN "
                        f"({', '.join(map(str, covered))}) ORDER BY k").column(0).to_pylist()
    assert got.tolist() == by_hand and len(got) == 4096 - 5


@pytest.mark.parametrize("n", [1, 3, 5, 50])
def test_worst_n_are_the_covered_cells_of_lowest_mean_f(store, demos, n):
    got = goal_set_keys(store, REACH, f"worst:{n}:v1")
    by_hand = store.sql(f"SELECT goal_key FROM (SELECT goal_key, avg(-length) AS f FROM "
                        f"v1.episodes GROUP BY goal_key ORDER BY f, goal_key LIMIT {n}) "
                        "ORDER BY goal_key").column(0).to_pylist()
    assert got.tolist() == by_hand
    assert len(got) == min(n, 5)


@pytest.mark.parametrize("goals, error, message", [
    ("worst:0:v1", InvalidData, "N >= 1"),
    ("worst:x:v1", InvalidData, "N >= 1"),
    ("worst:3", InvalidData, "N >= 1"),
    ("uncovered:cheetah", SchemaMismatch, "of task 'halfcheetah', not 'reach'"),
])
def test_bad_goal_sets_are_one_line(store, demos, goals, error, message):
    store.ingest([flat_episode(5)], task="halfcheetah", op="test", name="cheetah")
    before = store_files(store)
    with pytest.raises(error, match=message):
        goal_set_keys(store, REACH, goals)
    assert store_files(store) == before


def test_rollout_and_eval_take_goal_sets(store, demos):
    pytest.importorskip("pybullet")
    from irpo_train.task.task import choose_goals

    keys = choose_goals(REACH, "worst:2:v1", 0, store)
    assert np.array_equal(keys, goal_set_keys(store, REACH, "worst:2:v1"))
    with pytest.raises(InvalidData, match="needs the store"):
        choose_goals(REACH, "uncovered:v1", 0)


def test_uncovered_n_draws_n_of_the_uncovered_cells_with_the_seed(store, demos):
    every = set(goal_set_keys(store, REACH, "uncovered:v1").tolist())
    a = goal_set_keys(store, REACH, "uncovered:40:v1", seed=1)
    assert len(a) == 40 and set(a.tolist()) <= every
    assert np.array_equal(a, goal_set_keys(store, REACH, "uncovered:40:v1", seed=1))
    assert not np.array_equal(a, goal_set_keys(store, REACH, "uncovered:40:v1", seed=2))
    with pytest.raises(InvalidData, match="N >= 1"):
        goal_set_keys(store, REACH, "uncovered:0:v1")
