"""One bad file never makes a store unusable: a damaged, linked or FIFO card in `cards/`, a
package whose card offer fails, a damaged run record — each is reported and skipped; `verify`
names it and `gc` sets it aside. Card values that would make later commands fail are refused
when the card is read."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from irpo_data.task import card as cards
from tests.factories import reach_version

runner = CliRunner()
POINT = Path(__file__).resolve().parents[1] / "cards" / "point.toml"


def invoke(store, *args):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def plant(store, kind: str, tmp_path: Path) -> str:
    folder = store.root / "cards"
    folder.mkdir(exist_ok=True)
    path = folder / "point.toml"
    if kind == "unparsable":
        path.write_text("name = [")
    elif kind == "altered":
        path.write_text(POINT.read_text().replace("count = 3", "count = 0", 1))
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "symlink":
        outside = tmp_path / "outside.toml"
        outside.write_text(POINT.read_text())
        path.symlink_to(outside)
    return "cards/point.toml"


KINDS = ["unparsable", "altered", "fifo", "symlink"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_bad_card_in_the_store_is_skipped_by_every_command(store, tmp_path, kind):
    reach_version(store, [(1, 4)])
    rel = plant(store, kind, tmp_path)
    for args in (("list",), ("sql", "SELECT count(*) AS n FROM v1.episodes"), ("show", "v1"),
                 ("cards",)):
        out = invoke(store, *args)
        assert out.exit_code == 0, (args, out.output)
    out = invoke(store, "cards", "--format", "json")
    assert "point" not in [r["name"] for r in json.loads(out.stdout)]
    assert f"skipped store {store.root}: {rel}" in out.stderr
    out = invoke(store, "verify")
    assert out.exit_code == 10 and f"BAD {rel}: skipped" in out.output


@pytest.mark.parametrize("kind", ["unparsable", "altered", "fifo"])
def test_gc_sets_a_bad_card_aside_and_verify_is_clean_again(store, tmp_path, kind):
    reach_version(store, [(1, 4)])
    plant(store, kind, tmp_path)
    out = invoke(store, "gc")
    assert out.exit_code == 0 and "set aside (damaged): cards/point.toml -> damaged/" in out.output
    assert not os.path.lexists(store.root / "cards" / "point.toml")
    cards._ADDED.clear()
    out = invoke(store, "verify")
    assert out.exit_code == 0, out.output


def test_a_linked_card_is_never_followed_nor_moved(store, tmp_path):
    plant(store, "symlink", tmp_path)
    invoke(store, "gc")
    assert (store.root / "cards" / "point.toml").is_symlink()
    assert (tmp_path / "outside.toml").read_text() == POINT.read_text()


def test_card_add_of_a_fifo_is_refused_without_blocking(store, tmp_path):
    fifo = tmp_path / "card.toml"
    os.mkfifo(fifo)
    out = invoke(store, "card", "add", str(fifo))
    assert out.exit_code == 6 and "not a regular file" in out.output


def test_a_damaged_run_record_is_set_aside_by_gc(store):
    reach_version(store, [(1, 4)])
    (store.root / "runs").mkdir(exist_ok=True)
    (store.root / "runs" / "run-1.json").write_text('{"config": {"iterations": "many"}')
    (store.root / "refs" / "runs").mkdir(parents=True, exist_ok=True)
    (store.root / "refs" / "runs" / "last").write_text("run-1")
    assert invoke(store, "verify").exit_code == 10
    out = invoke(store, "gc")
    assert out.exit_code == 0 and "runs/run-1.json -> damaged/runs/run-1.json." in out.output
    assert not (store.root / "refs" / "runs" / "last").exists()
    out = invoke(store, "verify")
    assert out.exit_code == 0, out.output


def _package(tmp_path: Path, monkeypatch, lines: str) -> None:
    dist = tmp_path / "site" / "bad_cards-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-cards\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[irpo_data.cards]\n{lines}\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    cards._offered_cards.cache_clear()


def test_a_package_whose_card_offer_fails_is_skipped(store, tmp_path, monkeypatch):
    (tmp_path / "site" / "raising_pkg").mkdir(parents=True)
    (tmp_path / "site" / "raising_pkg" / "__init__.py").write_text("raise RuntimeError('boom')")
    (tmp_path / "site" / "broken_pkg").mkdir()
    (tmp_path / "site" / "broken_pkg" / "__init__.py").write_text("")
    (tmp_path / "site" / "broken_pkg" / "x.toml").write_text("name = [")
    _package(tmp_path, monkeypatch, "boom = raising_pkg:card.toml\nbroken = broken_pkg:x.toml\n"
             "good = tests.cards:point.toml")
    reach_version(store, [(1, 4)])
    assert invoke(store, "list").exit_code == 0
    out = invoke(store, "cards", "--format", "json")
    assert out.exit_code == 0, out.output
    names = [r["name"] for r in json.loads(out.stdout)]
    assert "reach" in names and "boom" not in names and "broken" not in names
    assert "RuntimeError: boom" in out.stderr and "task broken" in out.stderr
    out = invoke(store, "demos", "--task", "reach", "--goals", "sample:1")
    assert out.exit_code == 0, out.output


def test_a_task_folder_that_does_not_exist_is_one_line(store, monkeypatch):
    monkeypatch.setenv("IRPO_TASKS", "/nonexistent")
    out = invoke(store, "cards")
    assert out.exit_code == 6 and "IRPO_TASKS='/nonexistent' is not a folder" in out.output


@pytest.mark.parametrize("change, says", [
    (("start = -1.0", "start = nan"), "start and step must be finite"),
    (("step = 1.0", "step = inf"), "start and step must be finite"),
    (("count = 3", "count = 100000000"), "more than the 10,000,000"),
    (("max_episode_steps = 20", "max_episode_steps = 0"), "max_episode_steps must be in"),
])
def test_card_values_that_would_fail_later_are_refused_on_add(store, tmp_path, change, says):
    bad = tmp_path / "point.toml"
    assert change[0] in POINT.read_text()
    bad.write_text(POINT.read_text().replace(*change, 1))
    out = invoke(store, "card", "add", str(bad))
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code == 6 and len(lines) == 1 and says in lines[0], out.output
