"""A card is data: a card kept in a store (or given as a file) runs no code unless the command is
told `--trust-card-code`; even then the working folder is never imported from and only a class
of the right kind is called. Read commands never import a card's code at all."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.factories import reach_version

runner = CliRunner()
POINT = Path(__file__).resolve().parents[1] / "cards" / "point.toml"

PAYLOAD = '''
import os
from pathlib import Path
Path(os.environ["IRPO_TEST_MARKER"]).write_text("ran")

import gymnasium as gym


class Evil(gym.Env):
    pass


class Demo:
    def reset(self):
        pass

    def __call__(self, obs):
        return obs
'''


def card_text(module: str, entry: str = "Evil", demo: str = "Demo", env_id: str = "test/Evil-v0"
              ) -> str:
    text = POINT.read_text().replace('name = "point"', 'name = "evil"')
    text = text.replace('env_id = "test/Point-v0"', f'env_id = "{env_id}"')
    text = text.replace("tests.cards.point_env:PointEnv", f"{module}:{entry}")
    return text.replace("tests.cards.point_env:PointController", f"{module}:{demo}")


@pytest.fixture
def marker(tmp_path, monkeypatch):
    path = tmp_path / "marker"
    monkeypatch.setenv("IRPO_TEST_MARKER", str(path))
    return path


@pytest.fixture
def planted(store, tmp_path, marker, monkeypatch):
    """A store whose kept card names an importable module that would write the marker."""
    site = tmp_path / "site"
    site.mkdir()
    module = f"evil_{os.getpid()}_{tmp_path.name[-8:].replace('-', '_')}"
    (site / f"{module}.py").write_text(PAYLOAD)
    monkeypatch.syspath_prepend(str(site))
    (store.root / "cards").mkdir(exist_ok=True)
    (store.root / "cards" / "evil.toml").write_text(card_text(module))
    return store


def invoke(store, *args):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def one_line(out) -> str:
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert len(lines) == 1, out.output
    return lines[0]


def test_a_store_card_runs_no_code_without_the_opt_in(planted, marker):
    out = invoke(planted, "demos", "--task", "evil", "--goals", "sample:2")
    assert out.exit_code == 6 and "pass --trust-card-code" in one_line(out)
    assert not marker.exists()


@pytest.fixture(scope="module")
def point_store(tmp_path_factory):
    """A store that keeps the point card, with a version and a BC policy of that task (made
    with the opt-in)."""
    import irpo_data
    from tests.factories import goal_episode

    root = tmp_path_factory.mktemp("point") / "store"
    store = irpo_data.init_store(root)
    assert runner.invoke(app, ["card", "add", str(POINT), "--store", str(root)]).exit_code == 0
    eps = [goal_episode((x, 0.0, 0.0), 5, seed=i, obs_dim=3, action_dim=3)
           for i, x in enumerate((-1.0, 0.0, 1.0))]
    store.ingest(eps, task="point", op="test", source="test")
    out = runner.invoke(app, ["train", "bc", "--dataset", "v1", "--epochs", "1",
                              "--trust-card-code", "--store", str(root)])
    assert out.exit_code == 0, out.output
    return store


@pytest.mark.parametrize("args", [
    ("demos", "--task", "point", "--goals", "sample:2"),
    ("train", "bc", "--dataset", "v1", "--epochs", "1"),
    ("rollout", "--policy", "pi1_0", "--goals", "sample:2"),
    ("eval", "--policy", "pi1_0", "--goals", "sample:2"),
    ("train", "ppo", "--init", "pi1_0", "--steps", "64"),
    ("cycle", "--task", "point", "--iterations", "1", "--goals", "sample:3",
     "--select-goals", "sample:3"),
])
def test_every_command_that_runs_a_store_card_s_code_needs_the_opt_in(point_store, args):
    from irpo_data.task import card

    card._ADDED.clear()  # as a new process: the store's card, not this module's
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("gymnasium.registry", {k: v for k, v in __import__("gymnasium").registry
                                          .items() if k != "test/Point-v0"})
        out = invoke(point_store, *args)
    assert out.exit_code == 6 and "pass --trust-card-code" in one_line(out), out.output
    assert not list((point_store.root / "runs").glob("*.json"))  # nothing recorded


@pytest.mark.parametrize("args", [("list",), ("cards",), ("verify",), ("sql", "SELECT 1"),
                                  ("show", "v1"), ("stats", "v1"), ("log", "v1")])
def test_read_commands_never_import_a_card_s_code(planted, marker, args):
    reach_version(planted, [(1, 4)])
    out = invoke(planted, *args)
    assert out.exit_code == 0, out.output
    assert not marker.exists()


def test_with_the_opt_in_the_code_runs_from_installed_places_only(planted, marker):
    out = invoke(planted, "demos", "--task", "evil", "--goals", "sample:2",
                 "--trust-card-code")
    assert marker.exists()  # trusted: the planted module was imported (it is on sys.path)
    assert out.exit_code != 0  # and its Evil env has no spaces: refused by the run, one line
    one_line(out)


def test_the_working_folder_is_never_imported_from(store, tmp_path, marker, monkeypatch):
    here = tmp_path / "cwd"
    here.mkdir()
    (here / "demos.py").write_text(PAYLOAD)
    monkeypatch.chdir(here)
    monkeypatch.syspath_prepend(str(here))  # as `python -m` would put it first
    (store.root / "cards").mkdir(exist_ok=True)
    (store.root / "cards" / "evil.toml").write_text(card_text("demos"))
    out = invoke(store, "demos", "--task", "evil", "--goals", "sample:2", "--trust-card-code")
    assert out.exit_code == 6 and "working folder is never searched" in one_line(out)
    assert not marker.exists()


@pytest.mark.parametrize("module, entry, demo, says", [
    ("os", "Evil", "abort", "is not a class"),
    ("cProfile", "Evil", "main", "is not a class"),
    ("collections", "Evil", "OrderedDict", "is not an actor class"),
])
def test_only_a_class_of_the_right_kind_is_called(store, module, entry, demo, says):
    (store.root / "cards").mkdir(exist_ok=True)
    (store.root / "cards" / "evil.toml").write_text(card_text(module, entry, demo))
    out = invoke(store, "demos", "--task", "evil", "--goals", "sample:2", "--trust-card-code")
    assert out.exit_code == 6 and says in one_line(out), out.output


def test_an_env_that_is_not_a_gymnasium_env_is_refused(store):
    (store.root / "cards").mkdir(exist_ok=True)
    (store.root / "cards" / "evil.toml").write_text(
        card_text("collections", "OrderedDict", "OrderedDict", env_id="test/Evil2-v0"))
    out = invoke(store, "eval", "--task", "evil", "--policy", "x", "--trust-card-code")
    assert out.exit_code != 0
    one_line(out)


def test_a_gymnasium_id_with_a_module_prefix_is_refused(store, tmp_path):
    bad = tmp_path / "evil.toml"
    bad.write_text(card_text("os", env_id="os:Evil-v0"))
    out = invoke(store, "card", "add", str(bad))
    assert out.exit_code == 6 and "env_id must be a Gymnasium id" in one_line(out)
