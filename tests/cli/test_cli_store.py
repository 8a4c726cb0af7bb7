"""The store's promises through the CLI: one line for every kind of damage, nothing in the store
changed, and every other version still usable."""

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.factories import reach_version, store_files

runner = CliRunner()


def run(store, *args: str):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def _one_line_error(result, code: int, message: str) -> None:
    assert result.exit_code == code, result.output
    lines = [x for x in result.output.splitlines() if x.strip() and not x.startswith("warning")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in result.output


@pytest.fixture
def two(store):
    a = reach_version(store, [(1, 4), (2, 3)])
    b = reach_version(store, [(2, 2), (5, 3)], seed=10)
    return store, a, b


def _flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 1
    path.write_bytes(bytes(data))


def test_a_damaged_segment_is_one_line_on_every_read(two, tmp_path):
    store, a, _ = two
    _flip(store.segment_path(a.manifest["segments"][0]))
    before = store_files(store)
    for args in (("sql", "SELECT count(*) FROM v1.steps"),
                 ("export", "parquet", "v1", str(tmp_path / "out")),
                 ("sql", "SELECT * FROM v1.episodes")):
        _one_line_error(run(store, *args), 10, "cannot be queried" if args[0] == "sql"
                        else "is damaged")
    assert run(store, "sql", "SELECT count(*) AS n FROM v2.steps", "--format", "csv"
               ).output.splitlines()[-1] == "5"
    assert store_files(store) == before


def test_gc_refuses_on_a_damaged_manifest_and_list_shows_it(two):
    store, a, _ = two
    (a.folder / "manifest.json").write_text("")
    before = store_files(store)
    _one_line_error(run(store, "gc"), 10, "gc removed nothing")
    assert store_files(store) == before
    listed = run(store, "list", "--format", "csv")
    assert listed.exit_code == 0 and "BROKEN" in listed.output and "v2" in listed.output
    verify = run(store, "verify")
    assert verify.exit_code == 10 and "manifest.json: not JSON" in verify.output
    assert "Traceback" not in verify.output


def test_gc_reports_a_symlink_and_leaves_it(two, tmp_path):
    store, *_ = two
    (store.root / "versions" / "elsewhere").symlink_to(tmp_path)
    for _ in range(2):
        out = run(store, "gc")
        assert out.exit_code == 0 and "left alone: versions/elsewhere is a symlink" in out.output
    assert (store.root / "versions" / "elsewhere").is_symlink()


def test_outputs_inside_the_store_are_refused(two):
    store, *_ = two
    before = store_files(store)
    seg = next((store.root / "segments").glob("*.parquet"))
    _one_line_error(run(store, "sql", "SELECT 1 AS a", "--format", "parquet", "--out", str(seg)),
                    6, "inside the store")
    _one_line_error(run(store, "export", "parquet", "v1", str(store.root / "versions")), 6,
                    "inside the store")
    _one_line_error(run(store, "plot", "coverage", "v1", "--out", str(store.root / "c.png")), 6,
                    "inside the store")
    assert store_files(store) == before


def test_the_same_boost_twice_names_the_version_that_has_it(two):
    store, *_ = two
    first = run(store, "boost", "v1", "v2")
    assert first.exit_code == 0 and first.output.startswith("v3 ")
    again = run(store, "boost", "v1", "v2")
    assert again.exit_code == 0 and again.output.startswith("v3 ")
    assert "already in the store as v3; nothing new written" in again.output
    named = run(store, "boost", "v1", "v2", "--name", "merged")
    assert "already in the store as v3, merged" in named.output
    assert sorted(store.refs()) == ["merged", "v1", "v2", "v3"]


def test_a_version_of_one_episode_says_one_episode(two):
    store, *_ = two
    kept = run(store, "filter", "v1", "--where", "length = 4")
    assert kept.exit_code == 0, kept.output
    assert kept.output.startswith("v3 ") and "(1 episode, 4 steps)" in kept.output


def test_tag_and_untag(two):
    store, a, _ = two
    _one_line_error(run(store, "tag", "v1", a.id[:8]), 6, "reads as an id prefix")
    assert run(store, "tag", "v1", "best").exit_code == 0
    _one_line_error(run(store, "tag", "v2", "BEST"), 4, "differs only in case")
    _one_line_error(run(store, "untag", "v1"), 6, "automatic name")
    out = run(store, "untag", "best")
    assert out.exit_code == 0 and f"it named version {a.id}" in out.output
    _one_line_error(run(store, "show", "best"), 3, "no version, policy or run 'best'")


def test_a_legacy_name_duckdb_cannot_take_is_left_out_of_sql_with_a_warning(two):
    store, a, _ = two
    (store.root / "refs" / "main").write_text(a.id)  # made by hand, or by an older irpo-data
    out = run(store, "sql", "SELECT count(*) AS n FROM v1.episodes", "--format", "csv")
    assert out.exit_code == 0 and out.output.splitlines()[-1] == "2", out.output
    assert "warning: main is left out of sql" in out.output


def test_a_ref_holding_a_path_is_damaged(two):
    store, *_ = two
    (store.root / "refs" / "evil").write_text("../../../etc/passwd")
    _one_line_error(run(store, "show", "evil"), 10, "'evil' is damaged")
    _one_line_error(run(store, "gc"), 10, "refs/evil")


def test_sources_put_a_name_on_each_episodes_producer(two):
    store, a, _ = two
    reach_version(store, [(3, 4)], source=f"version:{a.id}", name="derived")
    out = run(store, "sql", "SELECT DISTINCT s.source_name, s.kind FROM derived.episodes "
              "JOIN sources s USING (source)", "--format", "csv")
    assert out.exit_code == 0 and out.stdout.splitlines() == ["source_name,kind", "v1,version"]
