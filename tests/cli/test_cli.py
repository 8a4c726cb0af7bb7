"""The CLI contract (docs/design.md): forms, exit codes, one-line errors, store untouched."""

from __future__ import annotations

import json
import subprocess
import sys

import click
import pytest
from typer.main import get_command
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.factories import reach_version, store_files

runner = CliRunner()


def run(store, *args: str):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def snapshot(store) -> dict[str, str]:
    return store_files(store)


@pytest.fixture
def boosted(store):
    reach_version(store, [(1, 40), (2, 30), (2, 35), (3, 20)])
    reach_version(store, [(2, 25), (5, 10), (1, 40), (1, 39), (5, 9)], seed=100)
    store.tag("v1", "best")
    return store


def _commands(group: click.Group, prefix=()):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*prefix, name))
        else:
            yield (*prefix, name)


@pytest.mark.parametrize("command", list(_commands(get_command(app))))
def test_every_command_has_help(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0
    assert "Usage" in result.output and len(result.output.splitlines()) > 3


def test_init_list_show_log_tag(tmp_path):
    root = tmp_path / "s"
    assert runner.invoke(app, ["init", "--store", str(root)]).exit_code == 0
    import irpo_data

    store = irpo_data.open_store(root)
    reach_version(store, [(1, 4)])
    out = run(store, "list", "--format", "json")
    assert out.exit_code == 0 and json.loads(out.output)[0]["name"] == ["v1"]
    assert run(store, "show", "v1").exit_code == 0
    assert run(store, "tag", "v1", "best").exit_code == 0
    assert "best" in run(store, "list").output
    log = run(store, "log", "best", "--format", "json")
    assert json.loads(log.output)[0]["op"] == "test"


def test_list_gives_names_and_parents_as_arrays_outside_a_table(store):
    reach_version(store, [(1, 4)])
    reach_version(store, [(1, 3)], seed=1)
    assert run(store, "boost", "v1", "v2").exit_code == 0
    assert run(store, "tag", "v3", "best").exit_code == 0
    rows = {r["id"][:12]: r for r in json.loads(run(store, "list", "--format", "json").output)}
    boosted = rows[store.get("v3").id[:12]]
    assert boosted["name"] == ["v3", "best"] and boosted["parents"] == ["v1", "v2"]
    assert rows[store.get("v1").id[:12]]["parents"] == []
    table = run(store, "list").output
    assert "v3, best" in table and "v1 v2" in table  # a table joins them


@pytest.mark.parametrize("f", ["neg_length", "return", "neg_smoothness", "none",
                               "sql: -length + 10*success"])
def test_boost_forms(boosted, f):
    result = run(boosted, "boost", "--f", f, "v1", "v2")
    assert result.exit_code == 0, result.output
    assert result.output.startswith("v3 ")
    manifest = boosted.get("v3").manifest
    assert manifest["op"]["params"]["f"] == f


def test_boost_name_and_key_none(boosted):
    result = run(boosted, "boost", "--f", "return", "v1", "v2", "--name", "boosted")
    assert result.exit_code == 0 and "boosted" in result.output
    result = run(boosted, "boost", "--f", "neg_length", "--key", "none", "v1", "v2")
    assert result.exit_code == 0
    assert len(boosted.get("v3")) == 4  # the dataset keeps its size


def test_sql_formats(boosted, tmp_path):
    q = "SELECT goal_key, length FROM v1.episodes ORDER BY length DESC LIMIT 2"
    out = run(boosted, "sql", q, "--format", "json")
    assert json.loads(out.output) == [{"goal_key": 1, "length": 40}, {"goal_key": 2, "length": 35}]
    out = run(boosted, "sql", q, "--format", "csv")
    assert out.output.splitlines() == ["goal_key,length", "1,40", "2,35"]
    target = tmp_path / "r.parquet"
    out = run(boosted, "sql", "SELECT count(*) AS n FROM v2.steps", "--format", "parquet",
              "--out", str(target))
    import pyarrow.parquet as pq

    assert out.exit_code == 0 and pq.read_table(target).to_pylist() == [{"n": 123}]
    assert "40" in run(boosted, "sql", q).output


def test_stats_json_keys(boosted):
    out = run(boosted, "stats", "v1", "--format", "json")
    data = json.loads(out.output)
    for key in ("episodes", "steps", "length_mean", "length_std", "return_mean",
                "smoothness_mean", "success_rate", "goals_covered", "goal_cells"):
        assert key in data
    assert data["goal_cells"] == 4096 and data["episodes"] == 4


def test_diff_and_plots(boosted, tmp_path):
    assert run(boosted, "boost", "v1", "v2").exit_code == 0
    out = run(boosted, "diff", "v1", "v3", "--format", "json")
    assert json.loads(out.output)["cells_replaced"] == 2
    png = tmp_path / "c.png"
    assert run(boosted, "plot", "coverage", "v3", "--out", str(png)).exit_code == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args, code, message", [
    (("show", "v9"), 3, "no version, policy or run 'v9'"),
    (("boost", "v1", "v9"), 3, "no version 'v9'"),
    (("tag", "v1", "v2"), 6, "v-names are given automatically"),
    (("boost", "v1", "v2", "--name", "v9"), 6, "v-names are given automatically"),
    (("tag", "v1", "best"), 4, "already names"),
    (("tag", "v1", "BEST"), 4, "differs only in case"),
    (("boost", "v1", "v2", "--name", "best"), 4, "already names"),
    (("boost", "v1", "v2", "--f", "bogus"), 6, "unknown indicator"),
    (("boost", "v1", "v2", "--key", "cell"), 6, "unknown key"),
    (("sql", "COPY (SELECT 1) TO 'x.csv'"), 9, "refused a COPY"),
    (("sql", "SELECT * FROM read_csv('/etc/passwd')"), 9, "sandbox"),
    (("plot", "difficulty", "v1"), 6, "defines no goal difficulty"),
    (("sql", "SELECT 1 AS a", "--format", "csv", "--out", "/nonexistent/x.csv"), 6,
     "the folder /nonexistent does not exist"),
    (("tag", "v1", "policies"), 6, "reserved"),
    (("tag", "v1", "main"), 6, "reserved"),
    (("tag", "v1", "Information_Schema"), 6, "reserved"),
    (("tag", "v1", "cafe"), 6, "reads as an id prefix"),
    (("tag", "v1", "ok\n"), 6, "invalid name"),
    (("tag", "v1", "a/../../x"), 6, "invalid name"),
])
def test_errors_are_one_line_and_leave_the_store_unchanged(boosted, args, code, message):
    before = snapshot(boosted)
    result = run(boosted, *args)
    assert result.exit_code == code, result.output
    lines = [x for x in result.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert "Traceback" not in result.output
    assert snapshot(boosted) == before


def test_not_a_store(tmp_path):
    (tmp_path / "x").mkdir()
    result = runner.invoke(app, ["list", "--store", str(tmp_path / "x")])
    assert result.exit_code == 2 and "not an irpo-data store" in result.output


def test_verify_names_the_bad_file_and_gc_tidies(boosted):
    v = boosted.get("v1")
    seg = boosted.segment_path(v.manifest["segments"][0])
    (boosted.root / "segments" / ".tmp-99-x.parquet").write_bytes(b"partial")
    assert run(boosted, "verify").exit_code == 0
    out = run(boosted, "gc")
    assert out.exit_code == 0 and "1 files removed" in out.output
    seg.write_bytes(seg.read_bytes()[:100])
    out = run(boosted, "verify")
    assert out.exit_code == 10 and seg.name in out.output


def test_data_commands_do_not_import_torch(boosted):
    code = (
        "import sys; from irpo_cli.app import app\n"
        "from typer.testing import CliRunner\n"
        f"r = CliRunner().invoke(app, ['list', '--store', {str(boosted.root)!r}])\n"
        f"r2 = CliRunner().invoke(app, ['boost', 'v1', 'v2', '--store', {str(boosted.root)!r}])\n"
        "assert r.exit_code == 0 and r2.exit_code == 0, r2.output\n"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("argv", [["list"], ["sql", "SELECT count(*) FROM v1.steps"],
                                  ["--help"]])
def test_listing_starts_without_arrow_or_the_trainers_options(boosted, argv):
    """``list``, ``sql`` (as a table) and ``--help`` load neither pyarrow nor numpy; ``list``
    and ``sql`` not even the training commands (their options read the trainers' sources)."""
    code = (
        "import sys\nfrom irpo_cli.app import main\n"
        f"sys.argv = ['irpo-data', *{argv!r}, *(['--store', {str(boosted.root)!r}] "
        f"if {argv!r} != ['--help'] else [])]\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(sorted(m for m in ('pyarrow', 'numpy', 'irpo_cli.train_cmds') "
        "if m in sys.modules), file=sys.stderr)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    loaded = out.stderr.strip().splitlines()[-1]
    assert loaded == ("['irpo_cli.train_cmds']" if argv == ["--help"] else "[]"), out.stderr


@pytest.mark.parametrize("args, message", [
    (("--timeout", "0.5"), "time limit of 0.5 s (--timeout)"),
    (("--memory-limit", "nonsense"), "--memory-limit takes a size"),
    (("--timeout", "0"), "timeout must be > 0"),
])
def test_sql_limits_are_one_line(store, args, message):
    before = snapshot(store)
    out = run(store, "sql", "SELECT count(*) FROM range(1000000000000000::BIGINT)", *args)
    assert out.exit_code in (6, 11), out.output
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert snapshot(store) == before


def test_filter_makes_a_subset_version_and_refuses_an_empty_one(boosted):
    out = run(boosted, "filter", "v1", "--where", "length < 36", "--order-by", "length DESC",
              "--name", "short")
    assert out.exit_code == 0, out.output
    assert out.output.startswith("short ") and "kept 3 of 4 episodes" in out.output
    lengths = boosted.sql("SELECT length FROM short.episodes").column(0).to_pylist()
    assert lengths == [35, 30, 20]  # v1: 40, 30, 35, 20; kept and ordered
    before = snapshot(boosted)
    out = run(boosted, "filter", "v1", "--where", "length > 100")
    assert out.exit_code == 6 and out.output.strip().startswith("error: no episode of v1 matches")
    assert snapshot(boosted) == before


def test_commands_that_create_print_a_json_record(boosted):
    out = run(boosted, "boost", "v1", "v2", "--name", "b", "--format", "json")
    assert out.exit_code == 0, out.output
    record = json.loads(out.stdout)
    v = boosted.get("b")
    assert record == {"kind": "version", "name": "b", "id": v.id, "names": ["b"],
                      "task": "reach", "episodes": len(v), "steps": v.manifest["steps"],
                      "op": "boost", "params": v.manifest["op"]["params"],
                      "parents": v.parents, "reused": False}
    out = run(boosted, "filter", "v1", "--where", "length < 36", "--format", "json")
    assert json.loads(out.stdout)["params"]["kept"] == 3
    again = json.loads(run(boosted, "boost", "v1", "v2", "--format", "json").stdout)
    assert again["id"] == v.id and again["reused"] is True


def test_sql_help_names_every_table_a_query_can_read(boosted):
    tables = {r["table_name"] for r in boosted.sql(
        "SELECT DISTINCT table_name FROM information_schema.tables").to_pylist()}
    assert {"episodes", "steps", "versions", "evals", "policies", "runs"} <= tables
    text = " ".join(runner.invoke(app, ["sql", "--help"]).output.split())
    for table in tables:
        assert table in text, table
