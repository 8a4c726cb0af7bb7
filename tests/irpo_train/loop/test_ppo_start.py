"""The PPO start as a control: each iteration's PPO restarts V(s) (the paper) or continues the
critic π_{k-1}* learned (``ppo_start`` ``continue``, ``train ppo --value-from``). The choice is
on the card, the report says which ran, and the run replays to the same ids."""

from __future__ import annotations

import dataclasses

import pytest
import torch as th
from typer.testing import CliRunner

import irpo_data
from irpo_cli.app import app
from irpo_data.base.errors import InvalidData
from irpo_train.algos.kl_ppo import is_value_param
from irpo_train.loop.cycle import run_cycle
from irpo_train.policy.policy_io import load_policy
from irpo_train.replay.commands import CYCLE_FLAGS, cycle_command
from irpo_train.replay.reproduce import reproduce
from irpo_train.task.cycle_config import CycleConfig
from tests.irpo_train.loop.test_cycle import tiny


@pytest.fixture(scope="module")
def continued(tmp_path_factory):
    store = irpo_data.init_store(tmp_path_factory.mktemp("continue") / "store")
    run = run_cycle(store, tiny(ppo_start="continue", value_warmup_steps=0, bc_epochs=3))
    return store, run


def _step(run, k: int, kind: str) -> str:
    return next(s["output"] for s in run["steps"] if s["iteration"] == k and s["kind"] == kind)


def test_the_second_ppo_names_the_first_ones_policy_as_its_value_start(continued):
    store, run = continued
    first, second = (store.policies.get(_step(run, k, "ppo")) for k in (1, 2))
    assert "value_from" not in first.card  # iteration 1 starts V(s) afresh either way
    assert second.card["value_from"] == first.id
    assert run["config"]["ppo_start"] == "continue"
    assert "--ppo-start continue" in cycle_command(run["config"])


@pytest.mark.slow
def test_a_continued_cycle_replays_every_node_to_its_id(continued):
    store, run = continued
    result = reproduce(store, run["id"])
    assert [(n.op, n.status) for n in result.nodes if n.status != "same"] == []
    assert sum(n.op == "kl_ppo" for n in result.nodes) == 2


def test_the_report_page_says_which_start_ran():
    from irpo_train.report.report_page import _ppo_start_note

    assert "<b>continue</b>" in _ppo_start_note({"ppo_start": "continue"})
    for config in ({"ppo_start": "restart"}, {}):  # a run from before the option: the paper's
        assert "<b>restart</b> (the paper)" in _ppo_start_note(config)


@pytest.mark.slow
def test_the_cycle_command_and_the_report_say_which_start_ran(continued, tmp_path):
    store, run = continued
    assert "--ppo-start continue" in cycle_command(run["config"])
    out = CliRunner().invoke(app, ["report", run["id"], "--html", str(tmp_path / "page"),
                                   "--store", str(store.root)])
    assert out.exit_code == 0, out.output
    page = (tmp_path / "page" / "index.html").read_text()
    assert "PPO start: <b>continue</b>" in page


def test_every_cycle_setting_has_a_flag_in_the_command_that_makes_it_again():
    fields = {f.name for f in dataclasses.fields(CycleConfig)}
    assert fields == {name for name, _ in CYCLE_FLAGS}


def test_take_value_from_copies_the_critic_and_leaves_the_actor(continued):
    from irpo_train.algos.kl_ppo import KLPPO

    store, run = continued
    bc = load_policy(store.policies.get(_step(run, 2, "bc")).folder)
    star = load_policy(store.policies.get(_step(run, 1, "ppo")).folder)
    model = KLPPO.__new__(KLPPO)  # only its policy is used
    model.policy = load_policy(store.policies.get(_step(run, 2, "bc")).folder)
    model.take_value_from(star)
    after, theirs, actor = (p.state_dict() for p in (model.policy, star, bc))
    for key, value in after.items():
        expected = theirs[key] if is_value_param(key) else actor[key]
        assert th.equal(value, expected), key
    assert any(is_value_param(k) and not th.equal(theirs[k], actor[k]) for k in theirs)


@pytest.mark.parametrize("settings, message", [
    (dict(ppo_start="continue", iterations=1), "needs --iterations 2 or more"),
    (dict(ppo_start="resume"), "--ppo-start must be restart or continue"),
])
def test_a_start_that_cannot_run_is_refused_before_any_work(settings, message):
    with pytest.raises(InvalidData, match=message):
        tiny(**settings).check()


def test_value_from_an_unknown_policy_is_one_line_and_writes_nothing(continued):
    from tests.factories import store_files

    store, run = continued
    before = store_files(store)
    out = CliRunner().invoke(app, ["train", "ppo", "--init", _step(run, 1, "bc"),
                                   "--value-from", "no-such-policy", "--steps", "512",
                                   "--store", str(store.root)])
    assert out.exit_code != 0 and "no-such-policy" in out.output
    assert "Traceback" not in out.output
    assert store_files(store) == before
