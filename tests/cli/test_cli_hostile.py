"""A hostile user's round over the data commands, in one place: odd names and values, damaged
files and records, outputs that are not files, settings from the environment, symlinked
datasets. Every case must end in exactly one ``error:`` line with its exit code, no traceback,
and the store byte for byte as it was."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from typer.testing import CliRunner

import irpo_data
from irpo_cli.app import app
from tests.factories import reach_version, store_files, wait_for_query

runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A store with two versions and their boost, an export of v1, and a place for files."""
    from irpo_data.interop.parquet import export_parquet

    root = tmp_path_factory.mktemp("hostile")
    store = irpo_data.init_store(root / "store")
    reach_version(store, [(1, 40), (2, 30), (3, 20)])
    reach_version(store, [(2, 25), (5, 10)], seed=100)
    store.boost("v1", "v2")
    store.tag("v1", "best")
    export_parquet(store.get("v1"), root / "export")
    os.mkfifo(root / "fifo")
    (root / "folder").mkdir()
    (root / "linked").symlink_to(root / "export")
    return store, root


def _case(world, args, env=None):
    store, root = world
    args = [a.replace("{root}", str(root)) for a in args]
    before = store_files(store)
    out = runner.invoke(app, [*args, "--store", str(store.root)], env=env)
    assert store_files(store) == before, "the store changed"
    return out


CASES = [
    # names
    (("tag", "v1", "v2"), 6, "v-names are given automatically"),
    (("tag", "v1", "../../etc/passwd"), 6, "invalid name"),
    (("tag", "v1", "abcdef12"), 6, "reads as an id prefix"),
    (("tag", "v1", "main"), 6, "is reserved"),
    (("tag", "v1", "x" * 300), 6, "invalid name"),
    (("tag", "v1", "na\x00me"), 6, "invalid name"),
    (("boost", "v1", "v2", "--name", "v3"), 6, "v-names are given automatically"),
    (("tag", "v2", "best"), 4, "already names"),
    (("show", "nope"), 3, "no version, policy or run"),
    (("show", "v"), 3, "no version, policy or run"),
    (("untag", "v1"), 6, "is an automatic name; those are never removed"),
    # operations with bad settings
    (("boost", "v1", "v2", "--f", "__import__('os')"), 6, ""),
    (("boost", "v1", "v2", "--f", "(SELECT 1); DROP TABLE x"), 6, ""),
    (("boost", "v1", "v2", "--f", "no_such_f"), 6, ""),
    (("boost", "v1", "v2", "--key", "cell"), 6, "unknown key"),
    (("relabel", "v1"), 6, "has no success rule"),
    (("diff", "v1", "v2", "--f", "sql: no_such_column"), 6, "indicator 'sql: no_such_column'"),
    (("diff", "v1", "v2", "--cells", "--f", "sql: 'a' + 1"), 6, "failed: "),
    (("diff", "v1", "v2", "--f", "sql: 1; SELECT 2"), 9, ""),
    # SQL
    (("sql", "DELETE FROM v1.episodes"), 9, "refused a DELETE statement"),
    (("sql", "SELECT 1; SELECT 2"), 9, "one SELECT statement expected"),
    (("sql", "SELECT * FROM read_csv('/etc/passwd')"), 9, ""),
    (("sql", "COPY (SELECT 1) TO '/tmp/x.csv'"), 9, "refused a COPY statement"),
    (("sql", "SELECT * FROM (PIVOT v1.episodes ON goal_key USING count(*))"), 9,
     "PIVOT without an IN list"),
    (("sql", "SELECT 1", "--timeout", "-1"), 6, "timeout must be > 0"),
    (("sql", "SELECT 1", "--memory-limit", "lots"), 6, "--memory-limit takes a size"),
    (("sql", "SELECT range FROM range(100000000)", "--memory-limit", "10MB"), 11, ""),
    # outputs that are not regular files, or lie inside the store
    (("sql", "SELECT 1 AS x", "--format", "csv", "--out", "{root}/fifo"), 6, "it is a FIFO"),
    (("sql", "SELECT 1 AS x", "--format", "csv", "--out", "{root}/folder"), 6, ""),
    (("sql", "SELECT 1 AS x", "--format", "csv", "--out", "/missing/x.csv"), 6,
     "does not exist"),
    (("sql", "SELECT 1 AS x", "--format", "parquet"), 6, "--out"),
    (("sql", "SELECT 1 AS x", "--format", "xml"), 2, ""),
    (("export", "parquet", "v1", "{root}/store/versions/x"), 6, "inside the store"),
    (("plot", "coverage", "v1", "--out", "{root}/fifo"), 6, "it is a FIFO"),
    # imports of what is not a dataset
    (("import", "parquet", "{root}/linked"), 6, "holds symlinks"),
    (("import", "parquet", "{root}/folder"), 6, ""),
    (("import", "parquet", "{root}/missing"), 6, ""),
    (("import", "d4rl", "{root}/fifo"), 6, "not a regular file"),
    (("import", "d4rl", "/etc/passwd"), 6, ""),
    (("import", "minari", "../../etc"), 6, ""),
]


@pytest.mark.parametrize("args, code, message", CASES, ids=[" ".join(c[0])[:60] for c in CASES])
def test_a_hostile_input_is_one_line_and_leaves_the_store_as_it_was(world, args, code, message):
    out = _case(world, args)
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code == code, out.output
    if code != 2:  # 2: the argument parser's own usage message
        assert lines and lines[-1].startswith("error: ") and message in lines[-1], lines
        assert sum(x.startswith("error: ") for x in lines) == 1, lines
    assert "Traceback" not in out.output


@pytest.mark.parametrize("variable, value, message", [
    ("IRPO_LOCK_TIMEOUT", "abc", "IRPO_LOCK_TIMEOUT"),
    ("IRPO_LOCK_TIMEOUT", "-5", "IRPO_LOCK_TIMEOUT"),
])
def test_a_bad_setting_in_the_environment_is_one_line_naming_it(world, variable, value, message):
    out = _case(world, ["tag", "v1", "fine-name-" + variable.lower()], env={variable: value})
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code != 0 and lines[-1].startswith("error: ") and message in lines[-1], lines


def test_damaged_records_leave_every_reading_command_working(world):
    store, root = world
    runs = store.root / "runs"
    runs.mkdir(exist_ok=True)
    evals = store.root / "evals"
    evals.mkdir(exist_ok=True)
    planted = [runs / "run-9.json", evals / ("0" * 64 + ".json")]
    planted[0].write_text(json.dumps({"id": "run-9", "config": "x", "steps": 5}))
    planted[1].write_text("[" * 10_000 + "]" * 10_000)
    try:
        for args in (["sql", "SELECT count(*) AS n FROM versions"], ["list"], ["runs"],
                     ["verify"], ["policies"], ["show", "v1"]):
            out = runner.invoke(app, [*args, "--store", str(store.root)])
            assert "Traceback" not in out.output, (args, out.output)
            assert out.exit_code in (0, 10), (args, out.output)  # verify: 10 names the damage
        out = runner.invoke(app, ["verify", "--store", str(store.root)])
        assert "run-9.json" in out.output and ("0" * 12) in out.output
    finally:
        for p in planted:
            p.unlink()


LONG_PREDICATE = " AND ".join(f"length <> {i}" for i in range(5300))
"""About 100 KB of predicate: DuckDB's optimizer, which no interrupt reaches, spends minutes on
it (its parser and execution take a fraction of a second)."""

SLOW_TO_PLAN = [
    ("filter", "v1", "--where", LONG_PREDICATE),
    ("sql", f"SELECT * FROM v1.episodes WHERE {LONG_PREDICATE}"),
]


def _start(store, args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "irpo_cli.entry", *args, "--store",
                             str(store.root)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def _finish(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """The command's stdout and stderr; a command still running after ``timeout`` seconds is
    killed, and the test fails."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"still running after {timeout} s")


@pytest.mark.parametrize("args", SLOW_TO_PLAN, ids=["filter", "sql"])
def test_the_timeout_bounds_planning_a_long_predicate(world, args):
    store, _ = world
    before = store_files(store)
    started = time.monotonic()
    proc = _start(store, [*args, "--timeout", "2"])
    out, err = _finish(proc, 60)  # without the bound: minutes
    assert time.monotonic() - started < 20, "start-up, 2 s of planning, then stopped"
    assert proc.returncode == 11, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "time limit of 2 s" in lines[0] and len(lines[0]) < 300, err
    assert store_files(store) == before


@pytest.mark.parametrize("args", SLOW_TO_PLAN, ids=["filter", "sql"])
def test_ctrl_c_while_a_long_predicate_is_planned_is_one_line(world, args):
    store, _ = world
    proc = _start(store, [*args, "--timeout", "300"])
    wait_for_query(proc)
    time.sleep(1)  # inside the optimizer
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = _finish(proc, 30)
    assert time.monotonic() - sent < 2.5
    assert proc.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_a_run_record_with_string_metrics_is_one_line_from_report(world):
    store, _ = world
    v1, v3 = store.get("v1").id, store.get("v3").id
    metrics = {"success_rate": "abc", "return_mean": "-1", "length_mean": 3.0}
    run = {"id": "run-7", "status": "finished", "created": "today",
           "config": {"task": "reach", "iterations": 1, "start": v1},
           "steps": [{"iteration": 1, "kind": "boost", "output": v3},
                     {"iteration": 1, "kind": "eval_bc", "policy": "p", "metrics": metrics},
                     {"iteration": 1, "kind": "eval_ppo", "policy": "p",
                      "metrics": {**metrics, "success_rate": 0.5}}]}
    path = store.root / "runs" / "run-7.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(run))
    try:
        out = runner.invoke(app, ["report", "run-7", "--store", str(store.root)])
    finally:
        path.unlink()
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code != 0 and len(lines) == 1, out.output
    assert "run-7.json is damaged (a step's metrics are not an object of numbers)" in lines[0]


def test_a_string_reward_column_in_a_parquet_import_is_one_line(world, tmp_path):
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    store, root = world
    folder = tmp_path / "export"
    shutil.copytree(root / "export", folder)
    steps = pq.read_table(folder / "steps.parquet")
    i = steps.schema.get_field_index("reward")
    steps = steps.set_column(i, "reward", pa.array(["x"] * steps.num_rows))
    pq.write_table(steps, folder / "steps.parquet")
    out = _case(world, ["import", "parquet", str(folder)])
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code == 6 and len(lines) == 1, out.output
    assert "column reward is string, not numbers" in lines[0]


def test_ctrl_c_while_the_cli_is_still_importing_is_one_line_and_130():
    """The entry point catches an interrupt that lands inside its own imports (a user who
    presses Ctrl-C right after Enter): no traceback from inside an import, exit code 130."""
    script = textwrap.dedent("""
        import builtins
        real = builtins.__import__
        def interrupted(name, *args, **kwargs):
            if name == "irpo_cli" and args[2] and "app" in args[2]:  # the import of the app
                raise KeyboardInterrupt
            return real(name, *args, **kwargs)
        builtins.__import__ = interrupted
        from irpo_cli.entry import main
        main()
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 130, result.stderr
    assert result.stderr == "interrupted before the command began; nothing was changed\n"
    assert result.stdout == ""
