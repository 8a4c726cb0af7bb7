"""reproduce: a tiny cycle rebuilt from its lineage gets every id; an edited record differs from
that node down and not above; an import whose source is gone is refused in one line, with
nothing written."""

from __future__ import annotations

import json
import shutil

import pytest

import irpo_data
from irpo_data.base.errors import InvalidData
from irpo_train.loop.cycle import run_cycle
from irpo_train.replay.reproduce import reproduce
from tests.factories import reach_version, store_files
from tests.irpo_train.loop.test_cycle import tiny


@pytest.fixture(scope="module")
def cycle(tmp_path_factory):
    store = irpo_data.init_store(tmp_path_factory.mktemp("reproduce") / "store")
    run = run_cycle(store, tiny(iterations=1))
    return store, run


def _outputs(run) -> dict[str, str]:
    return {s["kind"]: s["output"] for s in run["steps"] if s.get("output")}


def test_a_tiny_cycle_is_rebuilt_with_every_id(cycle):
    store, run = cycle
    before = store_files(store)
    heard = []
    result = reproduce(store, run["id"], progress=lambda done, total, n: heard.append(done))
    assert result.kind == "run" and result.same
    assert [(n.kind, n.op) for n in result.nodes] == [
        ("version", "demos"), ("policy", "bc"), ("policy", "kl_ppo"), ("version", "rollout"),
        ("version", "boost"), ("eval", "eval"), ("eval", "eval")]
    assert all(n.rebuilt == n.id for n in result.nodes)
    assert {n.id for n in result.nodes if n.kind != "eval"} == set(_outputs(run).values())
    assert heard == list(range(len(result.nodes)))
    assert result.scratch is None
    assert store_files(store) == before  # the store is only read


def test_an_edited_parameter_differs_at_its_node_and_below(cycle, tmp_path):
    store, run = cycle
    copy = tmp_path / "copy"
    shutil.copytree(store.root, copy)
    star = _outputs(run)["ppo"]
    path = copy / "policies" / star / "card.json"
    card = json.loads(path.read_text())
    assert card["hyperparameters"]["kl_coef"] == 0.1
    card["hyperparameters"]["kl_coef"] = 0.5
    path.write_text(json.dumps(card))
    result = reproduce(irpo_data.open_store(copy), "run-1-D1", scratch=tmp_path / "scratch")
    checks = {n.label: n for n in result.nodes}
    assert list(checks) == ["run-1-D0", "run-1-pi1_0", "run-1-pi1_star", "run-1-R1", "run-1-D1"]
    assert [n.status for n in checks.values()] == ["same", "same", "differs", "differs",
                                                   "differs"]
    edited = checks["run-1-pi1_star"]
    assert (edited.field, edited.recorded_value, edited.rebuilt_value) == ("lambda.value", 0.1,
                                                                           0.5)
    below = checks["run-1-R1"]
    assert below.field in ("op.params.actor_ref", None), below  # None: it kept no episode
    assert result.scratch == str(tmp_path / "scratch")
    kept = irpo_data.open_store(result.scratch)
    assert kept.policies.get("run-1-pi1_star").card["hyperparameters"]["kl_coef"] == 0.5


def _imported(store, tmp_path):
    source = reach_version(store, [(1, 5), (2, 9), (3, 4)], name="made")
    folder = tmp_path / "exported"
    store.export_parquet(source, folder)
    imported = store.import_parquet(folder, name="imported")
    return folder, store.filter(imported, "length > 4", name="long")


def test_imports_and_filters_are_rebuilt_from_the_source_files(tmp_path):
    store = irpo_data.init_store(tmp_path / "store")
    _, long = _imported(store, tmp_path)
    result = reproduce(store, "long")
    assert [(n.op, n.status) for n in result.nodes] == [("import", "same"), ("filter", "same")]
    assert result.nodes[-1].id == long.id


@pytest.mark.parametrize("damage", ["missing", "changed"])
def test_a_missing_or_changed_source_is_one_line_and_nothing_is_written(tmp_path, damage):
    store = irpo_data.init_store(tmp_path / "store")
    folder, _ = _imported(store, tmp_path)
    steps = folder / "steps.parquet"
    if damage == "missing":
        steps.unlink()
    else:
        steps.write_bytes(steps.read_bytes() + b"\0")
    before = store_files(store)
    scratch = tmp_path / "scratch"
    with pytest.raises(InvalidData) as e:
        reproduce(store, "long", scratch=scratch)
    message = str(e.value)
    assert "\n" not in message and "imported" in message
    if damage == "missing":
        assert f"{steps} is missing" in message
    else:
        assert str(folder.resolve()) in message and "has changed" in message
    assert not scratch.exists()
    assert store_files(store) == before


def test_an_op_without_a_recipe_is_refused_before_any_work(tmp_path):
    store = irpo_data.init_store(tmp_path / "store")
    reach_version(store, [(1, 5)], name="made")
    with pytest.raises(InvalidData, match="made by 'test', which has no recipe"):
        reproduce(store, "made", scratch=tmp_path / "scratch")
    assert not (tmp_path / "scratch").exists()


def test_a_rebuild_its_op_refuses_differs_there_and_below(tmp_path):
    store = irpo_data.init_store(tmp_path / "store")
    _, long = _imported(store, tmp_path)
    store.boost("imported", "long", name="boosted")
    copy = tmp_path / "copy"
    shutil.copytree(store.root, copy)
    path = copy / "versions" / long.id / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["op"]["params"]["where"] = "no_such_column > 4"
    path.write_text(json.dumps(manifest))
    result = reproduce(irpo_data.open_store(copy), "boosted")
    checks = {n.label: n for n in result.nodes}
    assert [n.status for n in checks.values()] == ["same", "differs", "differs"]
    assert checks["long"].note.startswith("its rebuild was refused: ")
    assert "no_such_column" in checks["long"].note
    assert checks["boosted"].note == f"its input {long.id[:12]}… was not rebuilt"


def test_the_first_difference_looks_at_inputs_first_and_tells_absent_from_null():
    from irpo_train.replay.recorded import first_difference

    recorded = {"id": "a", "files": {"weights.pt": "1"}, "dataset": "d1", "metrics": {"x": 1}}
    rebuilt = {"id": "b", "files": {"weights.pt": "2"}, "dataset": "d2", "metrics": {"x": 2}}
    assert first_difference(recorded, rebuilt, "policy") == ("dataset", "d1", "d2")
    rebuilt["dataset"] = "d1"
    assert first_difference(recorded, rebuilt, "policy") == ("files.weights.pt", "1", "2")
    assert first_difference({"selection": {"every": 8}},
                            {"selection": {"every": 8, "select_goals": None}}, "policy") == (
        "selection.select_goals", "(absent)", None)
    assert first_difference({"id": "a", "created": "x"}, {"id": "b", "created": "y"},
                            "version") is None


def test_play_relabel_and_an_ordered_filter_are_rebuilt(tmp_path):
    pytest.importorskip("jsbsim")
    from irpo_train.rollouts.rollout import record_play

    store = irpo_data.init_store(tmp_path / "store")
    flights, _ = record_play(store, "attitude", 1, 60.0, name="play")
    demos, _ = store.relabel(flights, name="play_demos")
    store.filter(demos, "true", order_by="length DESC", limit=2, name="longest")
    result = reproduce(store, "longest")
    assert [(n.op, n.status) for n in result.nodes] == [
        ("play", "same"), ("relabel", "same"), ("filter", "same")]


def test_d4rl_and_minari_imports_are_rebuilt_and_a_changed_file_refused(tmp_path, monkeypatch):
    from tests.irpo_data.interop.interop_factories import make_d4rl_file, make_minari_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    store = irpo_data.init_store(tmp_path / "store")
    d4rl = store.import_d4rl(make_d4rl_file(tmp_path), name="hopper")
    made = make_minari_dataset(tmp_path, 3, True, "arrow", seed=1)
    minari = store.import_minari(made.dataset_id, name="mine")
    for ref, version in (("hopper", d4rl), ("mine", minari)):
        result = reproduce(store, ref)
        assert [(n.op, n.status, n.rebuilt) for n in result.nodes] == [
            ("import", "same", version.id)]
    path = tmp_path / "d4rl.hdf5"
    path.write_bytes(path.read_bytes()[:-1] + b"\1")
    with pytest.raises(InvalidData, match=f"its source {path} has changed since it was imported"):
        reproduce(store, "hopper")


def test_a_ppo_card_from_before_two_settings_rebuilds_with_the_recipe_it_ran(cycle, tmp_path,
                                                                             monkeypatch):
    """Cards written before ``update_threads`` and ``fused_adam`` lack them: their runs took
    the run's threads and SB3's Adam, and are rebuilt so, not with the preset's 2 threads and
    the fused Adam of today's runs. Here the card of such a run has the two fields taken out
    (its id stays that of the full card): the rebuild gives that card and those weights again,
    and with the preset's values instead, it would not."""
    from irpo_train.loop.train import train_ppo_from
    from irpo_train.task import ppo_config

    store, run = cycle
    copy = tmp_path / "copy"
    shutil.copytree(store.root, copy)
    kept = irpo_data.open_store(copy)
    old = train_ppo_from(kept, _outputs(run)["bc"], "reach", name="old", preset="tuned",
                         n_envs=2, env_processes=1, n_steps=64, batch_size=64,
                         total_timesteps=256, value_warmup_steps=0, update_threads=None,
                         fused_adam=False)
    path = old.folder / "card.json"
    card = json.loads(path.read_text())
    del card["hyperparameters"]["update_threads"], card["hyperparameters"]["fused_adam"]
    path.write_text(json.dumps(card))
    result = reproduce(irpo_data.open_store(copy), "old", scratch=tmp_path / "scratch")
    assert {n.label: n for n in result.nodes}["old"].status == "same"
    rebuilt = irpo_data.open_store(result.scratch).policies.get("old")
    assert rebuilt.card["files"] == card["files"]  # the same weights, byte for byte

    monkeypatch.setattr(ppo_config, "SETTINGS_BEFORE", {})  # the preset's values instead
    result = reproduce(irpo_data.open_store(copy), "old", scratch=tmp_path / "preset")
    node = {n.label: n for n in result.nodes}["old"]
    assert node.status == "differs"
    assert (node.field, node.rebuilt_value) in (("hyperparameters.fused_adam", True),
                                               ("hyperparameters.update_threads", 2))


@pytest.fixture(scope="module")
def by_success(tmp_path_factory):
    """A tiny cycle whose checkpoint selection ranks by success (Reach's card ranks by return)."""
    store = irpo_data.init_store(tmp_path_factory.mktemp("by-success") / "store")
    run = run_cycle(store, tiny(iterations=1, select_every=256, select_goals="sample:4",
                                select_by="success"))
    return store, run


def test_a_cycle_that_selects_by_success_is_rebuilt_with_every_id(by_success):
    store, run = by_success
    star = store.policies.get(_outputs(run)["ppo"])
    assert star.card["selection"]["rank"] == "success"
    result = reproduce(store, run["id"])
    assert [(n.op, n.status) for n in result.nodes if n.status != "same"] == []


def test_the_commands_a_report_prints_make_the_same_ids_in_a_fresh_store(by_success, tmp_path):
    import shlex

    from typer.testing import CliRunner

    from irpo_cli.app import app
    from irpo_train.replay.commands import run_commands

    store, run = by_success
    fresh = irpo_data.init_store(tmp_path / "fresh")
    lines = [c for c in run_commands(store, run) if not c.startswith("#")]
    assert "--select-by success" in lines[-2]
    for line in lines[:-1]:  # the last one writes the report
        words = shlex.split(line)[1:]
        out = CliRunner().invoke(app, [*words, "--store", str(fresh.root)])
        assert out.exit_code == 0, (line, out.output)
    rebuilt = fresh.run("run-1")
    assert _outputs(rebuilt) == _outputs(run)


def test_a_boost_of_two_imports_with_derived_cards_is_rebuilt_and_remade(tmp_path, monkeypatch):
    import shlex

    from typer.testing import CliRunner

    from irpo_cli.app import app
    from irpo_data.task import card as cards
    from irpo_train.replay.commands import lineage_commands
    from tests.irpo_data.interop.interop_factories import make_minari_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    store = irpo_data.init_store(tmp_path / "store")
    made = [make_minari_dataset(tmp_path, 3, obs_dim=3, action_dim=1, seed=i,
                                env_id="Pendulum-v1", dataset_id=f"test/pendulum{i}-v0",
                                success=False) for i in (1, 2)]
    a, b = (store.import_minari(str(m.path)) for m in made)
    assert a.manifest["op"]["params"]["task_derived"] is True
    boosted = store.boost(a, b, name="boosted")
    result = reproduce(store, "boosted")
    assert [(n.op, n.status) for n in result.nodes] == [
        ("import", "same"), ("import", "same"), ("boost", "same")]
    cards._ADDED.clear()  # a new process, a fresh store: no card of the task yet
    fresh = irpo_data.init_store(tmp_path / "fresh")
    for line in lineage_commands(store, boosted.id):
        if not line.startswith("#"):
            out = CliRunner().invoke(app, [*shlex.split(line)[1:], "--store", str(fresh.root)])
            assert out.exit_code == 0, (line, out.output)
    assert fresh.get("boosted").id == boosted.id
