"""Every command on a store on object storage (the in-memory backend: ``memory://``), side by side
with the same commands on a local store: the same ids, the same answers."""

from __future__ import annotations

import json
import uuid

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from irpo_data.core.storage.memory import MemoryStorage

runner = CliRunner()
GOALS = "keys:1000,1300,1600,1900"


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The same history made twice, on disk and on object storage: demos, an export imported
    again, a filter, a boost, BC and PPO on a pinned version, an evaluation."""
    tmp = tmp_path_factory.mktemp("remote-cli")
    name = f"cli-{uuid.uuid4().hex[:8]}"
    stores = {"local": str(tmp / "local"), "remote": f"memory://{name}/team"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("IRPO_CACHE_DIR", str(tmp / "cache"))
        for where in stores.values():
            for args in (("init", where),
                         ("demos", "--task", "reach", "--goals", GOALS, "--name", "demo"),
                         ("import", "parquet", str(tmp / "exported"), "--name", "imported"),
                         ("filter", "imported", "--where", "goal_key >= 1300", "--name", "some"),
                         ("boost", "demo", "some", "--name", "boosted"),
                         ("train", "bc", "--dataset", "demo", "--task", "reach", "--epochs",
                          "2"),
                         ("train", "ppo", "--init", "pi1_0", "--task", "reach", "--steps",
                          "256", "--value-warmup", "0", "--select-every", "0"),
                         ("eval", "--policy", "pi1_0", "--goals", "keys:1,2")):
                if args[0] == "import" and not (tmp / "exported").exists():
                    out = runner.invoke(app, ["export", "parquet", "demo", str(tmp / "exported"),
                                              "--store", where])
                    assert out.exit_code == 0, out.output
                store_args = [] if args[0] == "init" else ["--store", where]
                out = runner.invoke(app, [*args, *store_args])
                assert out.exit_code == 0, (args, out.output)
        yield {k: v for k, v in stores.items()}, tmp, mp
    MemoryStorage.forget(name)


def run(where, *args):
    return runner.invoke(app, [*args, "--store", where])


def _json(where, *args):
    out = run(where, *args, "--format", "json")
    assert out.exit_code == 0, out.output
    return json.loads(out.stdout)


def test_the_same_ids_and_answers(both):
    stores, _, _ = both
    seen = {}
    for kind, where in stores.items():
        versions = [(", ".join(v["name"]), v["id"]) for v in _json(where, "list")]  # names: arrays
        policies = sorted((p["name"], p["id"]) for p in _json(where, "policies"))
        diff = _json(where, "diff", "demo", "boosted")
        stats = _json(where, "stats", "boosted")
        log = [(e["kind"], e["id"]) for e in _json(where, "log", "pi1_star")]
        sql = run(where, "sql", "SELECT goal_key, length FROM boosted.episodes ORDER BY 1",
                  "--format", "csv").stdout
        evals = run(where, "sql", "SELECT policy_name, goals, success_rate FROM evals",
                    "--format", "csv").stdout
        seen[kind] = versions, policies, diff, stats, log, sql, evals
    assert seen["remote"] == seen["local"]
    assert [n for n, _ in seen["local"][0]] == ["demo", "imported", "some", "boosted"]
    assert [n for n, _ in seen["local"][1]] == ["pi1_0", "pi1_star"]


def test_show_tag_untag_verify_gc_report_reproduce(both):
    stores, tmp, _ = both
    where = stores["remote"]
    shown = [_json(w, "show", "boosted") for w in (where, stores["local"])]
    assert shown[0]["manifest"]["id"] == shown[1]["manifest"]["id"]
    assert shown[0]["stats"] == shown[1]["stats"]
    assert run(where, "tag", "boosted", "best").exit_code == 0
    assert run(where, "untag", "best").exit_code == 0
    out = run(where, "verify")
    assert out.exit_code == 0, out.output
    out = run(where, "gc", "--grace", "0")
    assert out.exit_code == 0 and "0 files removed" in out.output, out.output
    page = tmp / "page"
    out = run(where, "report", "boosted", "--html", str(page))
    assert out.exit_code == 0 and (page / "index.html").is_file(), out.output
    out = run(where, "reproduce", "boosted", "--check")
    assert out.exit_code == 0, out.output
    assert "all 4 nodes rebuilt with their recorded ids" in out.stderr
    out = run(where, "export", "parquet", "boosted", str(tmp / "again"))
    assert out.exit_code == 0, out.output
    assert (tmp / "again" / "steps.parquet").is_file()
