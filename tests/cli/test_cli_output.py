"""What the CLI prints is what the data holds: each format a command lists, parsed from stdout
alone; data printed literally; numbers at full precision."""

import csv
import io
import json
import re

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.factories import reach_version

runner = CliRunner()
TABLE_CHARS = set("│┃━┏┓┗┛┡┩└┘─")


def run(store, *args: str):
    return runner.invoke(app, [*args, "--store", str(store.root)])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    import irpo_data

    s = irpo_data.init_store(tmp_path_factory.mktemp("out") / "store")
    reach_version(s, [(1, 40), (2, 30), (2, 35), (3, 20)])
    reach_version(s, [(2, 25), (5, 10), (1, 40)], seed=100)
    s.boost("v1", "v2")
    return s


COMMANDS = [("list",), ("log", "v3"), ("stats", "v1"), ("diff", "v1", "v3"),
            ("sql", "SELECT goal_key, length, goal, 0.1 + 0.2 AS x FROM v3.episodes")]


def _choices(args) -> list[str]:
    """The formats that ``--help`` lists for the command."""
    import re

    help_text = runner.invoke(app, [args[0], "--help"]).output
    return re.search(r"--format\s+<([a-z|]+)>", help_text).group(1).split("|")


@pytest.mark.parametrize("args", COMMANDS, ids=lambda a: a[0])
def test_every_listed_format_is_honoured(store, args, tmp_path):
    formats = _choices(args)
    assert set(formats) == {"table", "csv", "json", "parquet"}
    for fmt in formats:
        if fmt == "parquet":
            out = tmp_path / f"{args[0]}.parquet"
            result = run(store, *args, "--format", fmt, "--out", str(out))
            assert result.exit_code == 0, result.output
            assert pq.read_table(out).num_rows >= 1
            continue
        result = run(store, *args, "--format", fmt)
        assert result.exit_code == 0, result.output
        if fmt == "json":
            json.loads(result.stdout)
        elif fmt == "csv":
            rows = list(csv.reader(io.StringIO(result.stdout)))
            assert len(rows) >= 2 and len({len(r) for r in rows}) == 1
            assert "\r" not in result.stdout
        if fmt != "table":
            assert not TABLE_CHARS & set(result.stdout)


def test_parquet_without_out_is_one_line(store):
    result = run(store, "list", "--format", "parquet")
    assert result.exit_code == 6 and result.output.startswith("error: --format parquet needs")


def test_csv_and_json_keep_full_precision(store):
    query = "SELECT 0.1::DOUBLE + 0.2::DOUBLE AS x, 1e-300 AS z, 1.0::FLOAT / 3 AS f32"
    rows = list(csv.DictReader(io.StringIO(run(store, "sql", query, "--format", "csv").stdout)))
    assert float(rows[0]["x"]) == 0.1 + 0.2 and float(rows[0]["z"]) == 1e-300
    assert rows[0]["x"] == "0.30000000000000004"
    data = json.loads(run(store, "sql", query, "--format", "json").stdout)
    assert data[0]["x"] == 0.1 + 0.2
    stats = json.loads(run(store, "stats", "v1", "--format", "json").stdout)
    assert stats["length_mean"] == 31.25 and stats["version"] == store.get("v1").id


@pytest.mark.parametrize("text", ["[/]", "[red]x[/red]", "\x1b[31mred\x1b[0m", "a\tb\nc"])
def test_data_prints_literally(store, text):
    literal = text.replace("'", "''")
    result = run(store, "sql", f"SELECT '{literal}' AS s")
    assert result.exit_code == 0, result.output
    shown = text.replace("\x1b", "\\x1b").replace("\t", "\\t").replace("\n", "\\n")
    assert shown in result.stdout and "\x1b" not in result.stdout


def test_tables_off_a_terminal_are_never_cut(store):
    v = store.get("v3")
    wide = "SELECT '" + "x" * 300 + "' AS wide, '" + v.id + "' AS id"
    result = run(store, "sql", wide)
    assert "x" * 300 in result.stdout and v.id in result.stdout and "…" not in result.stdout
    stats = run(store, "stats", "v3").stdout
    assert v.id in stats


def test_long_tables_say_how_many_rows_are_not_shown(store):
    result = run(store, "sql", "SELECT range AS i FROM range(1000)")
    assert result.exit_code == 0
    assert "950 more rows not shown" in result.output
    assert re.search(r"^ 49$", result.stdout, re.M) and not re.search(r"^ 50$", result.stdout,
                                                                       re.M)


def test_a_piped_table_pads_no_line_past_its_content(store):
    """One long cell (the manifest in ``show``) widens its column, not every line: off a
    terminal a table has no outer frame and no trailing padding."""
    shown = run(store, "show", "v3").stdout.splitlines()
    assert max(map(len, shown)) > 250  # the op row of the manifest, whole
    assert not [line for line in shown if line != line.rstrip()]
    short = [line for line in shown if line.lstrip().startswith(("kind", "names"))]
    assert short and all(len(line) < 100 for line in short), short
    listed = run(store, "list").stdout.splitlines()
    assert listed and not [line for line in listed if line != line.rstrip()]


def test_show_is_one_json_object(store):
    data = json.loads(run(store, "show", "v3", "--format", "json").stdout)
    assert data["manifest"]["id"] == store.get("v3").id and data["stats"]["episodes"] >= 1
    result = run(store, "show", "v3", "--format", "csv")  # csv is for a policy's --curve
    assert result.exit_code == 6 and "the other formats are for --curve" in result.output


def test_notices_go_to_stderr(store, tmp_path):
    result = run(store, "sql", "SELECT 1 AS a", "--format", "csv", "--out", str(tmp_path / "a"))
    assert result.stdout == "" and "wrote 1 row to" in result.stderr


def test_json_output_has_null_for_nan_and_the_infinities(store):
    out = run(store, "sql", "SELECT 'nan'::DOUBLE AS a, '-inf'::FLOAT AS b, "
              "[1.5, 'inf'::DOUBLE] AS c, 2 AS d", "--format", "json")
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout) == [{"a": None, "b": None, "c": [1.5, None], "d": 2}]


@pytest.mark.parametrize("fmt", ["csv", "json", "table", "parquet"])
def test_out_onto_a_fifo_or_a_folder_is_refused(store, tmp_path, fmt):
    import os

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for target, kind in ((fifo, "a FIFO"), (tmp_path, "a folder")):
        out = run(store, "sql", "SELECT 1 AS x", "--format", fmt, "--out", str(target))
        assert out.exit_code == 6, out.output
        assert f"it is {kind}, and an output is written (and replaced) as a regular file only" \
            in out.output
    assert fifo.is_fifo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]  # no temporary left


def test_out_through_a_symlink_is_refused_and_its_target_kept(store, tmp_path):
    target, link = tmp_path / "target.csv", tmp_path / "link.csv"
    target.write_text("old\n")
    link.symlink_to(target)
    out = run(store, "sql", "SELECT 7 AS x", "--format", "csv", "--out", str(link))
    assert out.exit_code == 6, out.output
    assert "it is a symlink" in out.output and "never written through a link" in out.output
    assert link.is_symlink() and target.read_text() == "old\n"


def test_a_full_disk_during_a_write_is_one_line_and_leaves_no_temporary(tmp_path):
    import errno

    from irpo_cli.output import _atomic
    from irpo_data.base.errors import InvalidData

    def write(path):
        path.write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(InvalidData, match="could not write .*x.csv: No space left on device"):
        _atomic(tmp_path / "x.csv", write)
    assert list(tmp_path.iterdir()) == []


def test_every_duckdb_type_shows_as_a_table_and_parquet_says_what_it_writes_as_text(
        store, tmp_path):
    out = run(store, "sql", "SELECT 'infinity'::DATE AS d, '-infinity'::TIMESTAMP AS t, "
              "INTERVAL 2 HOUR AS i, union_value(k := 1) AS u")
    assert out.exit_code == 0, out.output
    assert "infinity" in out.stdout and "02:00:00" in out.stdout
    target = tmp_path / "x.parquet"
    out = run(store, "sql", "SELECT INTERVAL 1 DAY AS i, union_value(k := 1) AS u, 2 AS n",
              "--format", "parquet", "--out", str(target))
    assert out.exit_code == 0, out.output
    assert "Parquet cannot hold i, u; written as text" in out.output
    assert pq.read_table(target).to_pylist() == [{"i": "1 day", "u": "1", "n": 2}]


@pytest.mark.parametrize("fmt, text", [("json", "[]"), ("csv", "")])
def test_an_empty_listing_in_json_or_csv(tmp_path, fmt, text):
    import irpo_data

    empty = irpo_data.init_store(tmp_path / "empty")
    out = run(empty, "policies", "--format", fmt)
    assert out.exit_code == 0, out.output
    assert out.stdout.strip() == text


@pytest.mark.parametrize("args", [("show", "v1"), ("sql", "SELECT * FROM range(200000)",
                                                   "--format", "csv")])
def test_a_reader_that_leaves_early_is_not_an_error(store, args):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "irpo_cli.app", *args, "--store", str(store.root)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()  # as `| head -1` does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()
    assert b"Traceback" not in err
