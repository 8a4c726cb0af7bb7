"""The commands a report lists make what they name: a run's `cycle` command, parsed by the CLI
itself, gives the run's config back field for field."""

from __future__ import annotations

import shlex
from dataclasses import asdict

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from irpo_train.loop import cycle as cycle_module
from irpo_train.replay.commands import command, cycle_command
from irpo_train.task.cycle_config import CycleConfig


@pytest.mark.parametrize("config", [
    CycleConfig(task="reach", iterations=2, f="neg_length", goals="keys:1,2,3"),
    CycleConfig(task="reach", iterations=3, f="sql: -length + 10*success",
                kl_coef=[1e-3, 0.1, 0.25], preset="authors", total_timesteps=32_768,
                value_warmup_steps=8_192,
                learning_rate=2e-5, envs=4, env_processes=2, ppo_goals="env",
                checkpoint_every=4096, select_every=0, select_goals="sample:8",
                log_std_floor=-0.5, bc_epochs=200, goals="sample:200",
                rollout_goals="worst:4", rollout_steps=5000, workers=2, seed=7),
])
def test_a_cycle_command_parses_back_to_its_config(config, monkeypatch, tmp_path):
    seen = {}

    def capture(store, made, plan=None):
        seen["config"] = made
        return "run-1"

    monkeypatch.setattr(cycle_module, "new_run", capture)
    monkeypatch.setattr(cycle_module, "resume", lambda *a, **k: None)
    import irpo_data

    store = irpo_data.init_store(tmp_path / "store")
    words = shlex.split(cycle_command(asdict(config)))
    assert words[:2] == ["irpo-data", "cycle"]
    out = CliRunner().invoke(app, [*words[1:], "--store", str(store.root)])
    assert out.exit_code == 0, out.output
    assert asdict(seen["config"]) == asdict(config)


def test_a_command_quotes_what_a_shell_would_split():
    assert command("filter", "v1", "--where", "success AND length < 40", "--limit", None) == (
        "irpo-data filter v1 --where 'success AND length < 40'")


@pytest.mark.parametrize("selection, spelled", [
    ({"every": 4096, "goals": 2, "select_goals": "keys:1,2", "rank": "return"}, True),
    ({"every": 4096, "goals": 2}, False),  # a card made before the goals were recorded
])
def test_a_ppo_command_names_the_goals_that_selected_its_checkpoint(selection, spelled):
    from types import SimpleNamespace

    from irpo_train.replay.registry import OPS

    card = {"algo": "kl_ppo", "init": "pi1_0", "preset": "paper", "seed": 3,
            "hyperparameters": {"kl_coef": 0.1, "total_timesteps": 8192}, "selection": selection}
    store = SimpleNamespace(policies=SimpleNamespace(get=lambda _: SimpleNamespace(card=card)))
    lines = OPS["kl_ppo"].command(store, {"id": "p"}, "pi1_star", "reach")
    words = shlex.split(lines[0])
    assert words[words.index("--select-every") + 1] == "4096"
    if spelled:
        assert words[words.index("--select-goals") + 1] == "keys:1,2" and len(lines) == 1
        assert words[words.index("--select-by") + 1] == "return"
    else:
        assert "--select-goals" not in words and "--select-goals" in lines[1]
