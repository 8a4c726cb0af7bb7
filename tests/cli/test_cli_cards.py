"""Task cards of one's own drive import -> BC -> eval: from a file (--card), from the store
(card add), from an installed package (an entry point), and derived from a dataset's env spec
(Pendulum-v1, which no card covers). A malformed card is one line naming the field."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

import irpo_data
from irpo_cli.app import app
from irpo_data.task import card as cards
from tests.factories import store_files

runner = CliRunner()
POINT = Path(__file__).resolve().parents[1] / "cards" / "point.toml"


def run(store, *args):
    out = runner.invoke(app, [*args, "--store", str(store.root)])
    assert out.exit_code == 0, out.output
    return out


def point_dataset(home: Path) -> str:
    """A Minari dataset recorded for the point env, its goals at the point grid's centres."""
    import gymnasium as gym

    from tests.irpo_data.interop.interop_factories import make_minari_dataset

    if "test/Point-v0" not in gym.registry:
        gym.register("test/Point-v0", entry_point="tests.cards.point_env:PointEnv",
                     max_episode_steps=20)
    corners = [(-1, -1, -1), (0, 0, 0), (1, 1, 1), (1, -1, 0)]
    made = make_minari_dataset(home, 4, dict_obs=True, obs_dim=3, action_dim=3, seed=4,
                               env_id="test/Point-v0", dataset_id="test/point-v0",
                               goal_of=lambda i: corners[i])
    return str(made.path)


def import_bc_eval(store, dataset: str, *card_args: str, trust: tuple[str, ...] = ()) -> dict:
    out = run(store, "import", "minari", dataset, "--task", "point", *card_args)
    assert out.output.startswith("v1 ")
    run(store, "train", "bc", "--dataset", "v1", "--epochs", "2", *card_args, *trust)
    out = run(store, "eval", "--policy", "pi1_0", "--goals", "sample:3", "--format", "json",
              *card_args, *trust)
    return json.loads(out.stdout)


TRUST = ("--trust-card-code",)


def test_a_card_from_a_file_drives_import_bc_and_eval(store, minari_home):
    got = import_bc_eval(store, point_dataset(minari_home), "--card", str(POINT), trust=TRUST)
    assert got["task"] == "point" and got["episodes"] == 3 and got["success_rate"] is not None
    assert store.get("v1").card.grid.size == 27


def test_a_card_kept_in_the_store_is_known_to_every_command_on_it(store, minari_home):
    out = run(store, "card", "add", str(POINT))
    assert out.output.startswith("point: env test/Point-v0, 27 goal cell(s)")
    assert (store.root / "cards" / "point.toml").read_bytes() == POINT.read_bytes()
    cards._ADDED.clear()  # as a new process: only the store knows the card
    got = import_bc_eval(irpo_data.open_store(store.root), point_dataset(minari_home),
                         trust=TRUST)
    assert got["task"] == "point"
    listed = json.loads(run(store, "cards", "--format", "json").stdout)
    assert {"name": "point", "source": f"store {store.root}", "env_id": "test/Point-v0",
            "cells": 27, "default_f": "neg_length"} in listed


def test_a_card_offered_by_an_installed_package_is_found(store, minari_home, tmp_path,
                                                         monkeypatch):
    dist = tmp_path / "site" / "point_cards-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: point-cards\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[irpo_data.cards]\npoint = tests.cards:point.toml\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    cards._offered_cards.cache_clear()
    assert cards.card_source("point").startswith("package ")
    got = import_bc_eval(store, point_dataset(minari_home))
    assert got["task"] == "point"


def test_a_dataset_of_an_env_without_a_card_gets_one_derived_from_its_env_spec(store,
                                                                               minari_home):
    from tests.irpo_data.interop.interop_factories import make_minari_dataset

    made = make_minari_dataset(minari_home, 3, obs_dim=3, action_dim=1, seed=2,
                               env_id="Pendulum-v1", dataset_id="test/pendulum-v0",
                               success=False)
    run(store, "import", "minari", str(made.path))
    v = store.get("v1")
    assert v.task == "pendulum-v1" and v.manifest["op"]["params"]["task_derived"] is True
    assert (store.root / "cards" / "pendulum-v1.toml").is_file()
    assert v.card.default_f == "return" and v.card.grid is None
    cards._ADDED.clear()
    store = irpo_data.open_store(store.root)
    run(store, "train", "bc", "--dataset", "v1", "--epochs", "2")
    out = run(store, "eval", "--policy", "pi1_0", "--goals", "sample:2", "--format", "json")
    got = json.loads(out.stdout)
    assert got["task"] == "pendulum-v1" and got["episodes"] == 2
    assert got["length_mean"] == 200  # Pendulum-v1's own time limit


@pytest.mark.parametrize("change, field", [
    (("policy_net = [16, 16]", "policy_nett = [16, 16]"), "unknown key 'policy_nett'"),
    (("max_episode_steps = 20", 'max_episode_steps = "20"'), "'max_episode_steps' must be"),
    (("step = 1.0\ncount = 3\n\n[[grid]]\nname = \"y\"",
      "step = 0.0\ncount = 3\n\n[[grid]]\nname = \"y\""), "grid axis 'x' needs"),
    (('name = "point"', 'name = "Point!"'), "'name' must be a task name"),
])
def test_a_malformed_card_is_one_line_naming_the_field_and_writes_nothing(store, tmp_path,
                                                                         change, field):
    bad = tmp_path / "bad.toml"
    text = POINT.read_text()
    assert change[0] in text
    bad.write_text(text.replace(change[0], change[1], 1))
    before = store_files(store)
    for args in (("card", "add", str(bad)),
                 ("demos", "--card", str(bad), "--task", "point", "--goals", "sample:2")):
        out = runner.invoke(app, [*args, "--store", str(store.root)])
        lines = [x for x in out.output.splitlines() if x.strip()]
        assert out.exit_code == 6 and lines == [lines[-1]] and field in lines[-1], out.output
    assert store_files(store) == before
    assert not os.path.exists(store.root / "cards" / "bad.toml")


def test_a_card_whose_name_a_built_in_card_has_is_refused(store, tmp_path):
    clash = tmp_path / "reach.toml"
    clash.write_text(POINT.read_text().replace('name = "point"', 'name = "reach"'))
    out = runner.invoke(app, ["card", "add", str(clash), "--store", str(store.root)])
    assert out.exit_code == 6 and "differs from the built-in card of that name" in out.output


def test_a_single_goal_task_evaluates_ten_episodes_by_default(store, minari_home):
    from tests.irpo_data.interop.interop_factories import make_minari_dataset

    made = make_minari_dataset(minari_home, 3, obs_dim=3, action_dim=1, seed=2,
                               env_id="Pendulum-v1", dataset_id="test/pendulum-v0",
                               success=False)
    run(store, "import", "minari", str(made.path))
    run(store, "train", "bc", "--dataset", "v1", "--epochs", "1", "--format", "json")
    got = json.loads(run(store, "eval", "--policy", "pi1_0", "--format", "json").stdout)
    assert got["episodes"] == 10 and got["success_rate"] is None
    kept = store.sql("SELECT goals FROM evals").column(0).to_pylist()
    assert kept == ["sample:10"]


def test_card_add_and_tag_print_a_json_record(store):
    out = run(store, "card", "add", str(POINT), "--format", "json")
    assert json.loads(out.stdout) == {"kind": "card", "name": "point",
                                      "env_id": "test/Point-v0", "cells": 27,
                                      "default_f": "neg_length"}
    from tests.factories import reach_version

    v = reach_version(store, [(1, 4)])
    out = run(store, "tag", "v1", "first", "--format", "json")
    assert json.loads(out.stdout) == {"kind": "name", "name": "first", "names": "version",
                                      "id": v.id}
