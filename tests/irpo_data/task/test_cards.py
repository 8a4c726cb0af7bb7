"""Task cards: shipped in the package, typed and strict, named only by the names listed."""

import re
import shutil
from pathlib import Path

import pytest

from irpo_data.base.errors import InvalidData, UnknownTask
from irpo_data.task.card import _load_task, cards_dir, list_tasks, load_task


@pytest.fixture
def cards(tmp_path, monkeypatch):
    """A copy of the shipped cards in IRPO_TASKS, to edit."""
    folder = tmp_path / "cards"
    shutil.copytree(cards_dir(), folder, ignore=shutil.ignore_patterns("__*"))
    monkeypatch.setenv("IRPO_TASKS", str(folder))
    _load_task.cache_clear()
    yield folder
    _load_task.cache_clear()


def test_the_shipped_cards_load_and_define_their_tasks():
    assert list_tasks() == ["attitude", "halfcheetah", "hopper", "reach"]
    reach = load_task("reach")
    assert reach.entry_point == "irpo_train.tasks.reach:ReachEnv"
    assert reach.max_episode_steps == 50 and reach.demonstrators == {
        "pid": "irpo_train.tasks.reach:ReachP"}
    assert load_task("hopper").entry_point is None


@pytest.mark.parametrize("name", ["../../etc/x", "reach/../reach", "/tmp/reach", "Reach", "",
                                  "reach.toml"])
def test_a_task_is_a_listed_name_never_a_path(name):
    with pytest.raises(UnknownTask, match="known tasks: attitude, halfcheetah, hopper, reach"):
        load_task(name)


@pytest.mark.parametrize("edit, message", [
    (("default_f = ", "defualt_f = "), "unknown key 'defualt_f'"),
    (('name = "reach"', 'name = "other"'), "differs from its file name"),
    (("max_episode_steps = 50", "max_episode_steps = \"50\""), "must be an integer"),
    (("count = 16", "count = 0"), "count >= 1"),
    (("count = 16", "cnt = 16"), "exactly name, start, step and count"),
    (('env_id = "irpo/Reach-v0"', ""), "'env_id' is missing"),
    (('pid = "irpo_train.tasks.reach:ReachP"', 'pid = "../x"'), "must be 'module:Class'"),
    (("[[grid]]", "[[grid]\n"), "does not parse"),
])
def test_a_malformed_card_is_refused_naming_the_key(cards, edit, message):
    path = cards / "reach.toml"
    path.write_text(path.read_text().replace(*edit, 1))
    with pytest.raises(InvalidData, match=message.replace("(", r"\(")):
        load_task("reach")


def test_a_misspelt_trainer_key_is_refused(cards):
    pytest.importorskip("torch")
    from irpo_train.loop.train import bc_config, ppo_config

    path = cards / "reach.toml"
    text = path.read_text()
    path.write_text(text.replace("[bc]", "[bc]\nepoch = 99", 1))
    with pytest.raises(InvalidData, match=r"\[bc\]: unknown key 'epoch'"):
        bc_config("reach")
    path.write_text(text.replace("[ppo]", "[ppo]\npresets = 'paper'", 1))
    _load_task.cache_clear()
    with pytest.raises(InvalidData, match=r"\[ppo\]: unknown key 'presets'"):
        ppo_config("reach")


@pytest.mark.parametrize("table, line, message", [
    ("[ppo.paper]", "kl_coef = 'abc'", "[ppo.paper]: kl_coef must be a number, not 'abc'"),
    ("[ppo.paper]", "n_steps = 9.5", "[ppo.paper]: n_steps must be an integer, not 9.5"),
    ("[ppo.paper]", "normalize_reward = 1", "normalize_reward must be true or false, not 1"),
    ("[ppo.paper]", "failure_penalty = '-1'", "failure_penalty must be a number or absent"),
    ("[bc]", "epochs = '300'", "[bc]: epochs must be an integer, not '300'"),
])
def test_a_trainer_value_of_the_wrong_type_is_refused_in_one_line(cards, table, line, message):
    pytest.importorskip("torch")
    from irpo_train.loop.train import bc_config, ppo_config

    path = cards / "reach.toml"
    text = path.read_text()
    key = line.split(" = ")[0]
    kept = "\n".join(x for x in text.split("\n") if not x.startswith(f"{key} "))
    path.write_text(kept.replace(table, f"{table}\n{line}", 1))
    _load_task.cache_clear()
    with pytest.raises(InvalidData, match=re.escape(message)):
        bc_config("reach") if table == "[bc]" else ppo_config("reach", "paper")


def test_a_value_the_trainer_refuses_names_the_cards_table(cards):
    pytest.importorskip("torch")
    from irpo_train.loop.train import bc_config, ppo_config

    path = cards / "reach.toml"
    text = path.read_text()
    path.write_text(text.replace("[ppo.paper]", "[ppo.paper]\nfailure_penalty = 0.5", 1))
    _load_task.cache_clear()
    with pytest.raises(InvalidData, match=r"^task card 'reach', \[ppo.paper\]: failure_penalty "
                       r"must be None or a finite negative number"):
        ppo_config("reach", "paper")
    with pytest.raises(InvalidData, match=r"^task card 'reach', \[ppo.paper\]: failure_penalty"):
        ppo_config("reach", "paper", n_envs=2)       # the card's value, whatever is given
    path.write_text(text)
    _load_task.cache_clear()
    with pytest.raises(InvalidData, match=r"^BCConfig: lr must be > 0$"):
        bc_config("reach", lr=0.0)                   # the value given, not the card's


def test_the_cards_are_package_data():
    from importlib import resources

    shipped = Path(str(resources.files("irpo_data.cards")))
    assert sorted(p.name for p in shipped.glob("*.toml")) == [
        "attitude.toml", "halfcheetah.toml", "hopper.toml", "reach.toml"]
