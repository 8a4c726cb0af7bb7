"""``irpo-data reproduce``: per node same or differs, progress on stderr, exit 1 on a difference,
a missing source in one line, and the store only read."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.cli.test_cli_train import one_error_line
from tests.factories import store_files

runner = CliRunner()


def run(root, *args):
    return runner.invoke(app, [*args, "--store", str(root)])


@pytest.fixture(scope="module")
def history(tmp_path_factory):
    """demos -> export -> import -> filter, boosted into the demos: no trainer, a few seconds."""
    import irpo_data

    tmp = tmp_path_factory.mktemp("reproduce")
    store = irpo_data.init_store(tmp / "store")
    root = store.root
    for args in (("demos", "--task", "reach", "--goals", "keys:1000,1300,1600,1900",
                  "--name", "demo"),
                 ("export", "parquet", "demo", str(tmp / "exported")),
                 ("import", "parquet", str(tmp / "exported"), "--name", "imported"),
                 ("filter", "imported", "--where", "goal_key >= 1300", "--name", "some"),
                 ("boost", "demo", "some", "--name", "boosted")):
        out = run(root, *args)
        assert out.exit_code == 0, out.output
    return store, tmp / "exported"


def test_check_says_same_for_every_node_and_writes_nothing(history):
    store, _ = history
    before = store_files(store)
    out = run(store.root, "reproduce", "boosted", "--check")
    assert out.exit_code == 0, out.output
    rows = [line for line in out.stdout.splitlines() if "│" in line]
    assert len(rows) == 4 and all(" same " in r for r in rows), out.stdout
    assert "reproduce 1/4: version demo (demos)" in out.stderr
    assert "all 4 nodes rebuilt with their recorded ids" in out.stderr
    assert store_files(store) == before


def test_json_names_each_node_with_both_ids(history):
    store, _ = history
    out = run(store.root, "reproduce", "boosted", "--format", "json")
    assert out.exit_code == 0, out.output
    got = json.loads(out.stdout)
    assert got["same"] and got["kind"] == "version" and got["scratch"] is None
    assert [(n["op"], n["status"]) for n in got["nodes"]] == [
        ("demos", "same"), ("import", "same"), ("filter", "same"), ("boost", "same")]
    assert got["nodes"][-1]["id"] == got["nodes"][-1]["rebuilt"] == store.resolve("boosted")


def test_an_edited_record_differs_there_and_below_and_exits_1(history, tmp_path):
    store, _ = history
    copy = tmp_path / "copy"
    shutil.copytree(store.root, copy)
    path = copy / "versions" / store.resolve("some") / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["op"]["params"]["where"] = "goal_key >= 1600"
    path.write_text(json.dumps(manifest))
    out = run(copy, "reproduce", "boosted", "--check", "--format", "json")
    assert out.exit_code == 1, out.output
    nodes = {n["label"]: n for n in json.loads(out.stdout)["nodes"]}
    assert {k: n["status"] for k, n in nodes.items()} == {
        "demo": "same", "imported": "same", "some": "differs", "boosted": "differs"}
    assert nodes["boosted"]["field"] == "op.params.new"
    assert "2 of 4 nodes differ; the first is version some" in out.stderr


def test_a_missing_source_is_one_line_and_nothing_is_written(history, tmp_path):
    store, exported = history
    moved = tmp_path / "moved"
    shutil.move(exported, moved)
    try:
        before = store_files(store)
        scratch = tmp_path / "scratch"
        out = run(store.root, "reproduce", "boosted", "--check", "--scratch", str(scratch))
        one_error_line(out, 6, f"{exported / 'steps.parquet'} is missing")
        assert "cannot rebuild version imported" in out.output
        assert not scratch.exists() and store_files(store) == before
    finally:
        shutil.move(moved, exported)


def test_scratch_keeps_the_rebuilt_store_and_must_be_new(history, tmp_path):
    store, _ = history
    scratch = tmp_path / "scratch"
    out = run(store.root, "reproduce", "some", "--scratch", str(scratch))
    assert out.exit_code == 0, out.output
    assert f"the rebuilt store is kept at {scratch}" in out.stderr
    assert run(scratch, "show", "some", "--format", "json").exit_code == 0
    one_error_line(run(store.root, "reproduce", "some", "--scratch", str(scratch)), 6,
                   "is not an empty folder")
    one_error_line(run(store.root, "reproduce", "some", "--scratch", str(store.root / "x")), 6,
                   "inside the store")


def test_a_bad_worker_count_is_refused_before_any_work(history, tmp_path):
    store, _ = history
    one_error_line(run(store.root, "reproduce", "some", "--workers", "0",
                       "--scratch", str(tmp_path / "scratch")), 6, "--workers must be between")
    assert not (tmp_path / "scratch").exists()
