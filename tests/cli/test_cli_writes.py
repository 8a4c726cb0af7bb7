"""What a command writes goes only where it says, as a hostile user would test it: a symlink at
every output path (pointing into the store, or at a file outside), a user's own files in a
report folder, a full disk, a result past --memory-limit, a writer killed midway. Each ends in
one ``error:`` line (or a whole result), with the link's target, the user's files and the store
as they were."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

import irpo_data
from irpo_cli.app import app
from irpo_data.base.outputs import MARK, STAGE_PREFIX
from tests.factories import reach_version, store_files

runner = CliRunner()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def one_error_line(out, codes=(4, 6), message: str = "") -> str:
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert out.exit_code in codes, out.output
    assert "Traceback" not in out.output, out.output
    errors = [x for x in lines if x.startswith("error: ")]
    assert len(errors) == 1 and errors[0] == lines[-1] and message in errors[0], lines
    return errors[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A store with two versions and their boost, an import and its filter, demos and a BC
    policy on them, and a file of the user's."""
    from irpo_train.loop.train import train_bc_on

    root = tmp_path_factory.mktemp("writes")
    store = irpo_data.init_store(root / "store")
    reach_version(store, [(1, 40), (2, 30), (3, 20)])
    reach_version(store, [(2, 25), (5, 10)], seed=100)
    store.boost("v1", "v2")
    _exported(store, root)
    made = runner.invoke(app, ["demos", "--task", "reach", "--goals", "keys:1000,1300",
                               "--name", "demo", "--store", str(store.root)])
    assert made.exit_code == 0, made.output
    train_bc_on(store, "demo", name="pi", epochs=1)
    (root / "outside.txt").write_text("the user's own file\n")
    return store, root


def _target(world, kind: str) -> Path:
    store, root = world
    if kind == "segment":
        return store.segment_path(store.get("v1").manifest["segments"][0])
    return root / "outside.txt"


def _fresh(world, name: str) -> Path:
    """A new, empty place under the world's folder for one case."""
    import uuid

    _, root = world
    folder = root / "cases" / f"{name}-{uuid.uuid4().hex[:6]}"
    folder.mkdir(parents=True)
    return folder


def _run(world, *args: str, env: dict[str, str] | None = None):
    store, _ = world
    return runner.invoke(app, [*args, "--store", str(store.root)], env=env)


def _refused_through_a_link(world, link: Path, target_kind: str, *args: str,
                            env: dict[str, str] | None = None, codes=(4, 6),
                            message: str = "") -> str:
    """Plant ``link`` -> the target, run the command: one error line, the target and the
    store as they were, verify clean."""
    store, _ = world
    target = _target(world, target_kind)
    before, files = _sha(target), store_files(store)
    link.symlink_to(target)
    try:
        line = one_error_line(_run(world, *args, env=env), codes)
        # a link into the store may be refused as a path inside it, before it is seen as a link
        assert message in line or target_kind == "segment" and "inside the store" in line, line
        assert link.is_symlink() and _sha(target) == before
        assert store_files(store) == files and store.verify().ok
        return line
    finally:
        link.unlink()


TARGETS = ("segment", "outside")


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.parametrize("args", [
    ("sql", "SELECT 1 AS x", "--format", "csv"),
    ("sql", "SELECT 1 AS x", "--format", "parquet"),
    ("sql", "SELECT 1 AS x"),
    ("list",),
    ("stats", "v1", "--format", "json"),
    ("stats", "v1"),
    ("report", "v1", "--format", "csv"),
    ("plot", "coverage", "v1"),
], ids=lambda a: " ".join(a[:3]))
def test_an_out_symlink_is_never_written_through(world, kind, args):
    link = _fresh(world, f"out-{kind}") / "result"
    line = _refused_through_a_link(world, link, kind, *args, "--out", str(link))
    assert "symlink" in line or "inside the store" in line


def test_a_record_shown_as_a_table_goes_to_out_not_to_stdout(world):
    out = _fresh(world, "record") / "stats.txt"
    done = _run(world, "stats", "v1", "--out", str(out))
    assert done.exit_code == 0, done.output
    assert "stats of v1" in out.read_text() and "stats of v1" not in done.stdout


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.parametrize("name", ["lineage.png", "coverage.png", "index.html", MARK])
def test_a_link_in_a_page_folder_of_an_earlier_page_is_never_written_through(world, kind, name):
    folder = _fresh(world, f"page-{kind}-{name}") / "page"
    assert _run(world, "report", "v3", "--html", str(folder)).exit_code == 0
    assert (folder / name).is_file()
    (folder / name).unlink()
    _refused_through_a_link(world, folder / name, kind, "report", "v3", "--html", str(folder))
    assert (folder / "index.html").exists() or name == "index.html"


@pytest.mark.parametrize("kind", TARGETS)
def test_overwrite_never_writes_through_a_link_either(world, kind):
    folder = _fresh(world, f"page-overwrite-{kind}")
    line = _refused_through_a_link(world, folder / "lineage.png", kind, "report", "v3",
                                   "--html", str(folder), "--overwrite", message="symlink")
    assert "lineage.png" in line
    assert sorted(p.name for p in folder.iterdir()) == []  # nothing of the page was left


@pytest.mark.parametrize("kind", TARGETS)
def test_export_parquet_never_writes_through_a_link(world, kind):
    folder = _fresh(world, f"parquet-{kind}")
    _refused_through_a_link(world, folder / "as-link", kind, "export", "parquet", "v1",
                            str(folder / "as-link"))
    (folder / "pq").mkdir()
    (folder / "pq" / "notes.txt").write_text("mine")
    _refused_through_a_link(world, folder / "pq" / "steps.parquet", kind, "export", "parquet",
                            "v1", str(folder / "pq"), "--overwrite", message="symlink")
    assert sorted(p.name for p in (folder / "pq").iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("kind", TARGETS)
def test_export_policy_never_writes_through_a_link(world, kind):
    folder = _fresh(world, f"policy-{kind}")
    _refused_through_a_link(world, folder / "pi.zip", kind, "export", "policy", "pi",
                            str(folder / "pi.zip"), "--overwrite", message="symlink")
    _refused_through_a_link(world, folder / "pi.zip.card.json", kind, "export", "policy", "pi",
                            str(folder / "pi.zip"), message="symlink")
    assert not (folder / "pi.zip").exists()  # refused before either file was written
    (folder / "files").mkdir()
    _refused_through_a_link(world, folder / "files" / "weights.pt", kind, "export", "policy",
                            "pi", str(folder / "files"), "--weights-only", "--overwrite",
                            message="symlink")


def test_export_policy_writes_both_files_and_a_folder_of_its_own(world):
    folder = _fresh(world, "policy-ok")
    assert _run(world, "export", "policy", "pi", str(folder / "pi.zip")).exit_code == 0
    assert sorted(p.name for p in folder.iterdir()) == ["pi.zip", "pi.zip.card.json"]
    one_error_line(_run(world, "export", "policy", "pi", str(folder / "pi.zip")), (4,),
                   "exists")
    out = _run(world, "export", "policy", "pi", str(folder / "files"), "--weights-only")
    assert out.exit_code == 0, out.output
    (folder / "files" / "notes.txt").write_text("mine")
    one_error_line(_run(world, "export", "policy", "pi", str(folder / "files"),
                        "--weights-only"), (4,), "pass --overwrite")
    out = _run(world, "export", "policy", "pi", str(folder / "files"), "--weights-only",
               "--overwrite")
    assert out.exit_code == 0, out.output
    assert (folder / "files" / "notes.txt").read_text() == "mine"
    out = _run(world, "eval", "--policy", str(folder / "files"), "--goals", "keys:1000")
    assert out.exit_code == 0, out.output  # the folder's files are the policy's, checked


@pytest.mark.parametrize("kind", TARGETS)
def test_export_minari_never_writes_through_a_link(world, kind):
    store, _ = world
    root = _fresh(world, f"minari-{kind}")
    env = {"MINARI_DATASETS_PATH": str(root)}
    (root / "ns").mkdir()
    _refused_through_a_link(world, root / "ns" / "x-v0", kind, "export", "minari", "v1",
                            "--id", "ns/x-v0", "--overwrite", env=env, message="symlink")
    _refused_through_a_link(world, root / "ns" / "namespace_metadata.json", kind, "export",
                            "minari", "v1", "--id", "ns/x-v0", env=env, message="symlink")


def test_a_minari_namespace_linked_into_the_store_is_refused(world):
    store, _ = world
    root = _fresh(world, "minari-store")
    versions = store.root / "versions"
    before = sorted(p.name for p in versions.iterdir())
    (root / "ns").symlink_to(versions)
    one_error_line(_run(world, "export", "minari", "v1", "--id", "ns/x-v0",
                        env={"MINARI_DATASETS_PATH": str(root)}), (6,), "symlink")
    (root / "deep").mkdir()
    (root / "deep" / "ns").symlink_to(versions)
    one_error_line(_run(world, "export", "minari", "v1", "--id", "x-v0",
                        env={"MINARI_DATASETS_PATH": str(root / "deep" / "ns")}), (6,),
                   "inside the store")
    assert sorted(p.name for p in versions.iterdir()) == before and store.verify().ok


def test_a_scratch_store_through_a_link_is_refused(world):
    folder = _fresh(world, "scratch")
    for kind in TARGETS:
        _refused_through_a_link(world, folder / "scratch", kind, "reproduce", "kept",
                                "--scratch", str(folder / "scratch"))


def test_the_store_s_reports_folder_linked_elsewhere_takes_no_page(world):
    store, _ = world
    version = store.get("v1").folder
    before = sorted(p.name for p in version.iterdir())
    (store.root / "reports").symlink_to(version)
    try:
        one_error_line(_run(world, "report", "v1", "--html", str(store.root / "reports" / "x")),
                       (6,))
    finally:
        (store.root / "reports").unlink()
    assert sorted(p.name for p in version.iterdir()) == before and store.verify().ok


def test_a_user_s_files_in_a_report_folder_are_theirs(world):
    folder = _fresh(world, "user-page")
    (folder / "index.html").write_text("my page")
    (folder / "mine.png").write_bytes(b"my figure")
    one_error_line(_run(world, "report", "v3", "--html", str(folder)), (4,),
                   "irpo-data did not fill it")
    assert (folder / "index.html").read_text() == "my page"
    out = _run(world, "report", "v3", "--html", str(folder), "--overwrite")
    assert out.exit_code == 0, out.output
    assert (folder / "mine.png").read_bytes() == b"my figure"
    listed = json.loads((folder / MARK).read_text())["files"]
    assert "index.html" in listed and "mine.png" not in listed
    (folder / "notes.txt").write_text("added later")
    out = _run(world, "report", "v1", "--html", str(folder))  # the tool's folder: drawn again
    assert out.exit_code == 0, out.output
    assert (folder / "mine.png").read_bytes() == b"my figure"
    assert (folder / "notes.txt").read_text() == "added later"
    now = json.loads((folder / MARK).read_text())["files"]
    assert "boosts.png" in listed and "boosts.png" not in now  # v1 has no boost: removed
    assert not (folder / "boosts.png").exists()
    assert sorted(p.name for p in folder.iterdir()) == sorted([*now, MARK, "mine.png",
                                                                 "notes.txt"])


def test_a_file_the_mark_does_not_list_is_not_replaced(world):
    folder = _fresh(world, "user-in-own") / "page"
    assert _run(world, "report", "v1", "--html", str(folder)).exit_code == 0
    (folder / "boosts.png").write_bytes(b"the user's")  # a name a page of v3 would write
    one_error_line(_run(world, "report", "v3", "--html", str(folder)), (4,),
                   "irpo-data did not write it")
    assert (folder / "boosts.png").read_bytes() == b"the user's"


# -- in a process of its own: a full disk, a result past the memory limit, a kill ----------


RUNNER = textwrap.dedent("""
    import atexit, importlib, os, resource, runpy, signal, sys
    rss, fsize, kill_at = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    def peak():  # VmHWM: this process's own peak (getrusage's also counts what exec replaced)
        line = next(x for x in open("/proc/self/status") if x.startswith("VmHWM:"))
        open(rss, "w").write(line.split()[1])
    atexit.register(peak)
    if kill_at:  # module:attr.path:n -> SIGKILL at that function's n-th call
        module, attr, n = kill_at.split(":")
        owner = importlib.import_module(module)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        real, calls = getattr(owner, name), []
        def killer(*args, **kwargs):
            calls.append(1)
            if len(calls) == int(n):
                os.kill(os.getpid(), signal.SIGKILL)
            return real(*args, **kwargs)
        setattr(owner, name, killer)
    if fsize:  # a disk that takes no more than fsize bytes per file
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    sys.argv = ["irpo-data", *sys.argv[4:]]
    runpy.run_module("irpo_cli.app", run_name="__main__")
""")


def _process(tmp_path: Path, *args: str, fsize: int = 0, kill_at: str = ""
             ) -> tuple[subprocess.CompletedProcess, float]:
    """The CLI in a process of its own: its result and its peak RSS in MB (``VmHWM``)."""
    rss = tmp_path / "rss.txt"
    rss.unlink(missing_ok=True)
    done = subprocess.run([sys.executable, "-c", RUNNER, str(rss), str(fsize), kill_at, *args],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})
    peak = int(rss.read_text()) / 1024 if rss.exists() else float("nan")
    return done, peak


def _one_line(done: subprocess.CompletedProcess, code: int, message: str) -> None:
    lines = [x for x in done.stderr.splitlines() if x.strip()]
    assert done.returncode == code, done.stderr
    assert "Traceback" not in done.stderr and len(lines) == 1, lines
    assert lines[0].startswith("error: ") and message in lines[0], lines


@pytest.mark.parametrize("fmt", ["csv", "json", "parquet"])
def test_memory_limit_bounds_what_the_writer_holds(store, tmp_path, fmt):
    """A result of about 1 GB under --memory-limit 100MB stops with one line naming the limit,
    the process never near the result's size (it held the whole result before it checked)."""
    out = tmp_path / f"big.{fmt}"
    query = "SELECT range AS i, repeat('x', 200) AS s FROM range(5000000)"
    done, peak = _process(tmp_path, "sql", query, "--format", fmt, "--out", str(out),
                          "--memory-limit", "100MB", "--store", str(store.root))
    _one_line(done, 11, "memory limit of 100MB")
    assert peak < 500, f"peak RSS {peak:.0f} MB for a 100MB limit"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rss.txt", "store"]
    small = "SELECT range AS i, repeat('x', 200) AS s FROM range(100000)"
    done, _ = _process(tmp_path, "sql", small, "--format", fmt, "--out", str(out),
                       "--memory-limit", "100MB", "--store", str(store.root))
    assert done.returncode == 0, done.stderr  # a result within the limit is written whole
    if fmt == "parquet":
        import pyarrow.parquet as pq

        assert pq.read_metadata(out).num_rows == 100000
    elif fmt == "csv":
        assert len(out.read_text().splitlines()) == 100001
    else:
        assert len(json.loads(out.read_text())) == 100000


@pytest.mark.parametrize("args", [
    ("sql", "SELECT range AS i, repeat('x', 50) AS s FROM range(2000)", "--format", "csv"),
    ("sql", "SELECT range AS i, repeat('x', 50) AS s FROM range(2000)", "--format", "json"),
    ("sql", "SELECT range AS i, repeat('x', 50) AS s FROM range(2000)"),  # a table of 50 rows
    ("list",),
    ("list", "--format", "csv"),
], ids=lambda a: " ".join(a[:1] + a[-2:]))
def test_a_full_disk_is_one_line_and_leaves_nothing(store, tmp_path, args):
    for n in range(12):
        reach_version(store, [(n + 1, 3)], seed=n, name=f"version-with-a-long-name-{n}")
    out = tmp_path / "result"
    done, _ = _process(tmp_path, *args, "--out", str(out), "--store", str(store.root),
                       fsize=300)
    _one_line(done, 6, f"could not write {out}: File too large")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rss.txt", "store"]


def test_a_full_disk_under_stdout_s_temporary_is_one_line(store, tmp_path):
    """csv and json on stdout are written by DuckDB into a temporary file first."""
    done, _ = _process(tmp_path, "sql", "SELECT range AS i FROM range(5000)", "--format", "csv",
                       "--store", str(store.root), fsize=300)
    _one_line(done, 6, "could not write the result: File too large")
    assert done.stdout == ""


def _exported(store, folder: Path):
    """A lineage that reproduce rebuilds without a trainer: import (of an export), filter."""
    v = reach_version(store, [(1, 5), (2, 4)], seed=7)
    store.export_parquet(v, folder / "exported")
    imported = store.import_parquet(folder / "exported", name="imported")
    return store.filter(imported, "length > 4", name="kept")


def test_a_killed_export_leaves_nothing_visible_and_the_next_cleans_up(store, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    reach_version(store, [(1, 5), (2, 4)])
    done, _ = _process(tmp_path, "export", "parquet", "v1", str(out / "pq"), "--store",
                       str(store.root), kill_at="pyarrow.parquet:write_table:2")
    assert done.returncode == -9, done.stderr
    left = list(out.iterdir())
    assert [p.name.startswith(STAGE_PREFIX) for p in left] == [True]  # one hidden staging
    assert (left[0] / "steps.parquet").is_file()  # killed between the two files
    done, _ = _process(tmp_path, "export", "parquet", "v1", str(out / "pq"), "--store",
                       str(store.root))
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["pq"]
    assert sorted(p.name for p in (out / "pq").iterdir()) == [MARK, "episodes.parquet",
                                                              "steps.parquet"]


def test_a_killed_reproduce_leaves_no_half_store(store, tmp_path):
    _exported(store, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    done, _ = _process(tmp_path, "reproduce", "kept", "--scratch", str(out / "scratch"),
                       "--store", str(store.root),
                       kill_at="irpo_train.replay.rebuild:Rebuilder.rebuild:2")
    assert done.returncode == -9, done.stderr
    assert [p.name.startswith(STAGE_PREFIX) for p in out.iterdir()] == [True]
    done, _ = _process(tmp_path, "reproduce", "kept", "--scratch", str(out / "scratch"),
                       "--store", str(store.root))
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["scratch"]
    assert irpo_data.open_store(out / "scratch").get("kept").name == "kept"
