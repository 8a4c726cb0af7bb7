"""Play data through the CLI: rollout --actor play, relabel, stats; bad input refused."""

from __future__ import annotations

import json

import pytest

from tests.cli.test_cli_train import one_error_line, run
from tests.factories import reach_version, store_files


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    import irpo_data

    store = irpo_data.init_store(tmp_path_factory.mktemp("play") / "store")
    out = run(store, "rollout", "--actor", "play", "--task", "attitude", "--episodes", "2",
              "--seconds", "120", "--name", "play")
    assert out.exit_code == 0, out.output
    assert "flew 2 flights, 2400 steps" in out.output
    return store


def test_relabel_then_stats_say_how_many_demos_per_hour(played):
    out = run(played, "relabel", "play", "--name", "demos")
    assert out.exit_code == 0, out.output
    assert "demos per hour of play" in out.output
    stats = json.loads(run(played, "stats", "demos", "--format", "json").stdout)
    assert stats["play_hours"] == pytest.approx(2400 * 0.1 / 3600)
    assert stats["demos_per_hour_of_play"] == pytest.approx(stats["episodes"]
                                                            / stats["play_hours"])
    assert stats["success_rate"] == 1.0
    log = run(played, "log", "demos").stdout
    assert "relabel" in log and "play" in log


@pytest.mark.parametrize("args, code, message", [
    (["rollout", "--actor", "play", "--task", "attitude", "--episodes", "0", "--seconds", "9"],
     6, "--episodes >= 1 and --seconds > 0"),
    (["rollout", "--actor", "play", "--task", "attitude", "--episodes", "3"], 6,
     "needs --task, --episodes and --seconds"),
    (["rollout", "--actor", "play", "--task", "attitude", "--episodes", "1", "--seconds", "1",
      "--goals", "grid"], 6, "--goals does not apply"),
    (["rollout", "--actor", "dance", "--policy", "x"], 6, "policy or play"),
    (["rollout", "--policy", "x", "--episodes", "3"], 6, "takes no --episodes"),
    (["rollout", "--actor", "play", "--task", "reach", "--episodes", "1", "--seconds", "1"], 6,
     "no play actor"),
    (["relabel", "play", "--task", "reach"], 5, "not 'reach'"),
    (["relabel", "nothing"], 3, "nothing"),
])
def test_bad_input_is_one_line_and_changes_nothing(played, args, code, message):
    before = store_files(played)
    one_error_line(run(played, *args), code, message)
    assert store_files(played) == before


def test_relabel_refuses_a_task_without_a_success_rule(tmp_path):
    import irpo_data

    store = irpo_data.init_store(tmp_path / "store")
    reach_version(store, [(1, 10)], name="reachy")
    before = store_files(store)
    one_error_line(run(store, "relabel", "reachy"), 6, "no success rule")
    assert store_files(store) == before
