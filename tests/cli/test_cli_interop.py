"""Import/export through the CLI: the forms of issue "store" and each bad input's one line."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.cli.test_cli import snapshot
from tests.irpo_data.interop.interop_factories import make_d4rl_file, make_minari_dataset

runner = CliRunner()


@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def run(store, *args):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def one_error_line(result, code: int, message: str) -> None:
    assert result.exit_code == code, result.output
    lines = [x for x in result.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines


def test_import_minari_by_id_and_path_then_export_both_backends(store, tmp_path, minari_home):
    import minari

    made = make_minari_dataset(tmp_path, 4, dict_obs=False, backend="hdf5")
    result = run(store, "import", "minari", made.dataset_id)
    assert result.exit_code == 0 and result.output.startswith("v1 "), result.output
    assert run(store, "import", "minari", str(made.path), "--name", "again").exit_code == 0
    for backend in ("arrow", "hdf5"):
        out = run(store, "export", "minari", "v1", "--id", f"mine/out-{backend}-v0",
                  "--format", backend)
        assert out.exit_code == 0, out.output
        ds = minari.load_dataset(f"mine/out-{backend}-v0")
        for got, want in zip(ds.iterate_episodes(), made.episodes, strict=True):
            np.testing.assert_array_equal(got.observations, want["observations"])
            np.testing.assert_array_equal(got.actions, want["actions"])


def test_import_d4rl_and_parquet_export(store, tmp_path):
    path = make_d4rl_file(tmp_path, unfinished=3)
    result = run(store, "import", "d4rl", str(path), "--name", "cheetah")
    assert result.exit_code == 0, result.output
    assert "4 episodes" in result.output  # 3 finished + the unfinished one, kept truncated
    out = run(store, "export", "parquet", "cheetah", str(tmp_path / "pq"))
    assert out.exit_code == 0
    import duckdb

    n = duckdb.sql(f"SELECT count(*) FROM '{tmp_path / 'pq' / 'steps.parquet'}'").fetchall()[0][0]
    assert n == 5 + 7 + 4 + 3


@pytest.mark.parametrize("case, code, message", [
    ("not_hdf5", 6, "not an HDF5"),
    ("lengths", 6, "rewards"),
    ("nan", 6, "non-finite value"),
    ("name_exists", 4, "already names"),
])
def test_d4rl_bad_input(store, tmp_path, case, code, message):
    run(store, "import", "d4rl", str(make_d4rl_file(tmp_path, name="ok.hdf5")), "--name", "x")
    if case == "not_hdf5":
        path = tmp_path / "junk.hdf5"
        path.write_text("not a file of arrays")
    elif case == "lengths":
        path = make_d4rl_file(tmp_path, overrides={"rewards": np.zeros(3, np.float32)})
    elif case == "nan":
        obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
        obs[6, 1] = np.nan
        path = make_d4rl_file(tmp_path, overrides={"observations": obs})
    else:
        path = make_d4rl_file(tmp_path, name="other.hdf5", seed=3)
    before = snapshot(store)
    name = "x" if case == "name_exists" else "y"
    result = run(store, "import", "d4rl", str(path), "--name", name)
    one_error_line(result, code, message)
    assert snapshot(store) == before


def test_nan_accepted_with_allow_nan(store, tmp_path):
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    obs[6, 1] = np.nan
    path = make_d4rl_file(tmp_path, overrides={"observations": obs})
    assert run(store, "import", "d4rl", str(path), "--allow-nan").exit_code == 0


def test_minari_bad_input(store, tmp_path, minari_home):
    (tmp_path / "notminari").mkdir()
    one_error_line(run(store, "import", "minari", str(tmp_path / "notminari")), 6,
                   "not a Minari dataset")
    made = make_minari_dataset(tmp_path, 2, dict_obs=True, goal_of=lambda i: [0.5, 0.0, 0.1])
    before = snapshot(store)
    one_error_line(run(store, "import", "minari", made.dataset_id, "--task", "reach"), 6,
                   "off the grid")
    assert snapshot(store) == before


def test_goal_keyed_minari_import(store, tmp_path, minari_home):
    from irpo_data.task.card import load_task

    centres = load_task("reach").grid.centers([10, 20, 30])
    made = make_minari_dataset(tmp_path, 3, dict_obs=True, goal_of=lambda i: centres[i])
    result = run(store, "import", "minari", str(made.path), "--task", "reach")
    assert result.exit_code == 0, result.output
    keys = store.sql("SELECT goal_key FROM v1.episodes").column("goal_key").to_pylist()
    assert keys == [10, 20, 30]
