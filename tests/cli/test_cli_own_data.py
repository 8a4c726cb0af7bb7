"""One's own data on an env no card covers (Pendulum-v1, its card derived on import): BC's
settings from the CLI and the card, early stopping said where it keeps an early epoch, PPO from a
BC without gSDE, and the task reported by its return (stats, eval, report, plot), with no
coverage or success rate where the task defines neither."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.cli.test_cli_cards import POINT

runner = CliRunner()


def run(store, *args, code: int = 0):
    out = runner.invoke(app, [*args, "--store", str(store.root)])
    assert out.exit_code == code, out.output
    return out


def pendulum(store, home: Path, seed: int = 2, lengths=(12, 12, 12), name: str | None = None):
    """A Minari dataset of Pendulum-v1 (random steps), imported: its task card is derived."""
    from tests.irpo_data.interop.interop_factories import make_minari_dataset

    made = make_minari_dataset(home, len(lengths), obs_dim=3, action_dim=1, seed=seed,
                               env_id="Pendulum-v1", dataset_id=f"test/pendulum-{seed}-v0",
                               success=False, lengths=lengths)
    run(store, "import", "minari", str(made.path), *(["--name", name] if name else []))


def test_early_stopping_that_keeps_an_early_epoch_says_so_on_stderr_and_in_the_card(
        store, minari_home):
    pendulum(store, minari_home)  # 36 random steps: the validation NLL is lowest early on
    out = run(store, "train", "bc", "--dataset", "v1", "--epochs", "100", "--lr", "0.03")
    card = store.policies.get("pi1_0").card
    m, hyper = card["metrics"], card["hyperparameters"]
    assert (hyper["epochs"], hyper["patience"], hyper["use_sde"]) == (100, 10, False)
    k = m["best_epoch"]
    assert k <= 50 and m["stopped_early"] and m["epochs_run"] == k + 10 < 100
    line = (f"BC kept epoch {k} of the 100 asked for: its validation NLL was the lowest, and "
            f"early stopping ended the run at epoch {k + 10} after 10 epochs without a lower "
            "one")
    assert m["kept"] == line and line in out.stderr.splitlines()
    assert f"epoch {k} of {k + 10} run" in out.stdout

    out = run(store, "train", "bc", "--dataset", "v1", "--epochs", "100", "--lr", "0.03",
              "--patience", "0", "--name", "every_epoch")
    m = store.policies.get("every_epoch").card["metrics"]
    assert m["best_epoch"] == k and m["epochs_run"] == 100 and not m["stopped_early"]
    assert m["kept"].startswith(f"BC kept epoch {k} of the 100 asked for") and (
        m["kept"] in out.stderr)
    # stopping early changes no weights: the kept epoch is the same policy
    assert (store.policies.get("every_epoch").folder / "weights.pt").read_bytes() == (
        store.policies.get("pi1_0").folder / "weights.pt").read_bytes()


def test_bc_s_settings_come_from_the_command_line_over_the_card(store, minari_home):
    pendulum(store, minari_home)
    run(store, "train", "bc", "--dataset", "v1", "--epochs", "3", "--sde", "--lr", "0.002",
        "--batch-size", "16", "--patience", "2")
    hyper = store.policies.get("pi1_0").card["hyperparameters"]
    assert (hyper["epochs"], hyper["use_sde"], hyper["lr"], hyper["batch_size"],
            hyper["patience"]) == (3, True, 0.002, 16, 2)
    out = run(store, "train", "bc", "--dataset", "v1", "--batch-size", "0", code=2)
    assert "--batch-size" in out.output


def test_the_card_s_bc_table_sets_bc_and_a_card_without_one_gets_the_untuned_defaults(
        tmp_path):
    from irpo_data.base.errors import InvalidData
    from irpo_data.task.card import derived_card, read_card
    from irpo_train.loop.train import bc_config
    from irpo_train.task.task import Task

    def point_with(table: str) -> Task:
        text = POINT.read_text()
        assert "[bc]\nepochs = 3\n" in text
        (tmp_path / "point.toml").write_text(text.replace("[bc]\nepochs = 3\n", table))
        return Task(read_card(tmp_path / "point.toml"))

    point = point_with("[bc]\nuse_sde = false\nlr = 3e-4\nbatch_size = 64\nepochs = 40\n"
                       "patience = 5\n")
    config = bc_config(point)
    assert (config.use_sde, config.lr, config.batch_size, config.epochs, config.patience) == (
        False, 3e-4, 64, 40, 5)
    assert bc_config(point, use_sde=True, epochs=None).use_sde is True  # the command line's

    derived = bc_config(Task(derived_card("Pendulum-v1")))
    assert (derived.use_sde, derived.epochs, derived.patience) == (False, 100, 10)
    reach = bc_config("reach")  # the paper's Table 7 values, as before
    assert (reach.use_sde, reach.epochs, reach.patience) == (True, 10, 0)
    with pytest.raises(InvalidData, match=r"\[bc\]: use_sde must be true or false"):
        bc_config(point_with("[bc]\nuse_sde = 1\n"))
    with pytest.raises(InvalidData, match=r"\[bc\]: patience must be >= 0"):
        bc_config(point_with("[bc]\npatience = -1\n"))


def test_ppo_from_a_bc_without_gsde_runs_without_it_and_says_so(store, minari_home):
    from irpo_data.base.errors import InvalidData
    from irpo_train.loop.train import train_ppo_from

    pendulum(store, minari_home)
    run(store, "train", "bc", "--dataset", "v1", "--epochs", "1")
    out = run(store, "train", "ppo", "--init", "pi1_0", "--steps", "512", "--value-warmup", "0",
              "--select-every", "256", "--select-goals", "sample:2")
    card = store.policies.get("pi1_star").card
    assert card["hyperparameters"]["use_sde"] is False and card["preset"] is None
    assert "PPO without gSDE, as π^0 (pi1_0) was trained" in out.stderr
    assert "preset None" not in out.stdout and "the trainer's default settings" in out.stdout
    assert "selection goals" not in out.stderr and "success" not in out.stderr
    with pytest.raises(InvalidData, match="the BC policy has use_sde=False"):
        train_ppo_from(store, "pi1_0", use_sde=True, total_timesteps=512,
                       value_warmup_steps=0)


def test_a_task_measured_by_its_return_is_reported_by_its_return(store, minari_home,
                                                                 tmp_path):
    pendulum(store, minari_home)
    pendulum(store, minari_home, seed=7, lengths=(9, 14))
    run(store, "boost", "--f", "return", "--key", "none", "v1", "v2", "--name", "best")

    table = run(store, "stats", "best").stdout
    assert "return_mean" in table and "return_max" in table
    assert not re.search(r"success|goals_covered|coverage|goal_cells", table), table
    got = json.loads(run(store, "stats", "best", "--format", "json").stdout)
    assert "success_rate" not in got and "goals_covered" not in got

    run(store, "train", "bc", "--dataset", "best", "--epochs", "1")
    out = run(store, "eval", "--policy", "pi1_0", "--goals", "sample:2")
    assert "return_mean" in out.stdout and "success" not in out.stdout
    assert re.search(r"eval: 2/2 episodes, [\d,]+ steps/s", out.stderr), out.stderr
    assert "goals" not in out.stderr and "succeeded" not in out.stderr

    rows = json.loads(run(store, "report", "best", "--format", "json").stdout)
    assert [r["measure"] for r in rows] == ["return"] * 3
    assert rows[-1]["demo_return_mean"] == got["return_mean"]
    shown = run(store, "report", "best").stdout
    assert "return" in shown and "cells succeeded" not in shown

    run(store, "report", "best", "--html", str(tmp_path / "page"))
    page = (tmp_path / "page" / "index.html").read_text()
    assert 'data-key="demo_return_mean"' in page and "Episode returns across each boost" in page
    for absent in ("cells with a successful demo", "success rate", "Coverage of the goal grid",
                   "goal difficulty"):
        assert absent not in page, absent
    assert (tmp_path / "page" / "boosts.png").stat().st_size > 10_000

    out = run(store, "plot", "returns", "v1", "best", "--out", str(tmp_path / "returns.png"))
    assert (tmp_path / "returns.png").stat().st_size > 10_000
    out = run(store, "plot", "coverage", "best", "--out", str(tmp_path / "c.png"), code=6)
    assert "plot returns" in out.output
