"""Options defined once: the CLI's defaults and help are the config dataclasses'."""

import dataclasses
import re

import pytest
import typer.main

from irpo_cli.app import app
from irpo_cli.options import CYCLE, PPO, fields_of
from irpo_train.task.bc_config import BCConfig
from irpo_train.task.cycle_config import CycleConfig
from irpo_train.task.ppo_config import KLPPOConfig


def _command(*path: str):
    cmd = typer.main.get_command(app)
    for name in path:
        cmd = cmd.get_command(None, name)
    return cmd


def test_cycle_defaults_are_the_configs():
    library = {f.name: f for f in dataclasses.fields(CycleConfig)}
    cli = {p.name: p.default for p in _command("cycle").params}
    renamed = {"lam": "kl_coef", "ppo_steps": "total_timesteps", "ppo_lr": "learning_rate",
               "value_warmup": "value_warmup_steps", "resume_run": None, "store": None,
               "card": None, "trust": None, "fmt": None}
    checked = 0
    for name, value in cli.items():
        field = renamed.get(name, name)
        if field is None or field in ("task",):
            continue
        f = library[field]
        want = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if field == "kl_coef" and want is not None:
            want = ",".join(str(x) for x in want)
        assert value == want, (name, value, want)
        checked += 1
    assert checked >= 20


def test_every_field_has_help_that_the_cli_reads_from_the_class():
    assert (CYCLE, PPO) == (CycleConfig, KLPPOConfig)
    for cls in (CycleConfig, KLPPOConfig, BCConfig):
        docs = fields_of(cls)
        assert set(docs) == {f.name for f in dataclasses.fields(cls)}
        for f in dataclasses.fields(cls):
            assert docs[f.name].doc, f"{cls.__name__}.{f.name} has no help"
            want = f.default_factory() if f.default is dataclasses.MISSING else f.default
            assert docs[f.name].default == want, f.name
    assert fields_of(KLPPOConfig)["gamma"].doc == "Discount factor γ."
    assert fields_of(BCConfig)["net_arch"].default == [256, 256]


def test_train_ppo_help_is_the_fields_docstring_and_the_cards_presets():
    params = {p.name: p for p in _command("train", "ppo").params}
    assert params["steps"].help.startswith(fields_of(PPO)["total_timesteps"].doc)
    assert "reach paper: 1,250,000, authors: 10,000,000" in params["steps"].help
    assert params["kl_schedule"].default == KLPPOConfig.kl_schedule


def _leaves(group, prefix=()):
    """Every command below ``group``, the ones the app adds on first need among them."""
    ctx = group.context_class(group)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        if hasattr(cmd, "list_commands"):  # a group (typer's own click, not click's class)
            yield from _leaves(cmd, (*prefix, name))
        else:
            yield (*prefix, name), cmd


def test_every_option_of_every_command_says_what_it_does():
    missing = [f"{' '.join(path)} {p.opts[0]}"
               for path, cmd in _leaves(typer.main.get_command(app))
               for p in cmd.params
               if getattr(p, "opts", None) and p.opts[0].startswith("--") and not p.help
               and p.opts[0] != "--help"]
    assert missing == []


def test_version_prints_the_package_version():
    from importlib.metadata import version

    from typer.testing import CliRunner

    from irpo_cli.app import app

    out = CliRunner().invoke(app, ["--version"])
    assert out.exit_code == 0 and out.output.strip() == f"irpo-data {version('irpo-data')}"


def test_every_command_takes_the_one_store_option():
    """``--store`` is one definition: the same help everywhere (but for sweep's note of what its
    runs do with it) and text, so that a URL such as s3://bucket/prefix arrives whole."""
    from irpo_cli.options import StoreOpt

    want = StoreOpt.__metadata__[0].help
    stores = {" ".join(path): p for path, cmd in _leaves(typer.main.get_command(app))
              for p in cmd.params if getattr(p, "opts", None) == ["--store"]}
    assert len(stores) >= 30 and "card add" in stores and "reproduce" in stores
    for path, p in stores.items():
        assert p.type_descriptor.annotation is str, (path, p.type_descriptor)
        if path == "sweep":
            assert p.help.startswith(want.split(" (")[0] + " that every run writes into"), p.help
        else:
            assert p.help == want, (path, p.help)


@pytest.mark.parametrize("text, kind, want", [
    ("0.1", float, [0.1]), (" 1, 2 ,3", int, [1, 2, 3]), ("irpo,fixed", str, ["irpo", "fixed"]),
])
def test_a_comma_list_reads_each_item_as_its_kind(text, kind, want):
    from irpo_cli.options import comma_list

    assert comma_list(text, kind, "--x") == want


@pytest.mark.parametrize("text, kind, message", [
    ("0.1,,0.2", float, "--x '0.1,,0.2' has an empty item: give values separated by commas, "
                        "one per run"),
    ("0.1,", float, "has an empty item"),
    (",", str, "has an empty item"),
    ("0.1,abc", float, "--x takes numbers separated by commas, not '0.1,abc'"),
    ("1.5", int, "--x takes integers separated by commas"),
])
def test_a_comma_list_refuses_an_empty_or_mistyped_item_naming_the_flag(text, kind, message):
    from irpo_cli.options import comma_list
    from irpo_data.base.errors import InvalidData

    with pytest.raises(InvalidData, match=re.escape(message)):
        comma_list(text, kind, "--x", "one per run")
