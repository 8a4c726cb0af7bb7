"""The one writer of every output: whole or not at all, never through a link, never into a
store, and never over a user's file in a folder it fills."""

from __future__ import annotations

import errno
import json
import os

import pytest

import irpo_data
from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.base.outputs import (
    MARK,
    STAGE_PREFIX,
    OutputFolder,
    check_file,
    refuse_in_store,
    write_file,
    write_text,
)


def test_a_file_is_written_whole_and_replaces_the_old(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("old")
    write_text(path, "new")
    assert path.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


def test_a_failed_write_is_one_line_and_leaves_the_old_file_alone(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("old")

    def full(tmp):
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(InvalidData, match=r"could not write .*x.csv: No space left on device$"):
        write_file(path, full)
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


def test_a_writer_that_makes_no_file_is_refused(tmp_path):
    with pytest.raises(InvalidData, match="its writer made no file"):
        write_file(tmp_path / "x", lambda tmp: None)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("to", ["file", "missing", "folder"])
def test_a_symlink_at_the_path_is_refused_and_its_target_kept(tmp_path, to):
    target = tmp_path / "target"
    if to == "file":
        target.write_text("mine")
    elif to == "folder":
        target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    with pytest.raises(InvalidData, match="it is a symlink .*never written through a link"):
        write_text(link, "theirs")
    assert link.is_symlink()
    assert (target.read_text() == "mine") if to == "file" else (
        not target.exists() if to == "missing" else list(target.iterdir()) == [])


def test_what_is_not_a_regular_file_is_refused(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(InvalidData, match="it is a FIFO"):
        check_file(tmp_path / "fifo")
    with pytest.raises(InvalidData, match="it is a folder"):
        check_file(tmp_path)
    with pytest.raises(InvalidData, match="does not exist"):
        check_file(tmp_path / "missing" / "x")


def test_no_output_lands_in_any_store(tmp_path):
    """The store being used, any other store (a folder holding store.json above the resolved
    path), and a parent folder that is a link into one."""
    one = irpo_data.init_store(tmp_path / "one")
    other = irpo_data.init_store(tmp_path / "other")
    (tmp_path / "way-in").symlink_to(other.root / "versions")
    for path in (one.root / "x.csv", one.root / "segments" / "y", other.root / "cache" / "z",
                 tmp_path / "way-in" / "w.csv"):
        with pytest.raises(InvalidData, match="inside the store"):
            refuse_in_store(path, "output", one.root)
        with pytest.raises(InvalidData, match="inside the store"):
            write_text(path, "x")
    with pytest.raises(InvalidData, match="inside the store"):
        refuse_in_store(other.root, "output", one.root)
    assert not (other.root / "versions" / "w.csv").exists()
    assert one.verify().ok and other.verify().ok


def test_the_store_s_own_reports_folder_takes_outputs_unless_it_is_a_link(tmp_path):
    store = irpo_data.init_store(tmp_path / "store")
    (store.root / "reports").mkdir()
    write_text(store.root / "reports" / "x.txt", "fine")
    assert refuse_in_store(store.root / "reports" / "page", "report", store.root)
    with pytest.raises(InvalidData, match="inside the store"):  # the folder itself: no
        refuse_in_store(store.root / "reports", "report", store.root)
    (store.root / "reports" / "x.txt").unlink()
    (store.root / "reports").rmdir()
    (store.root / "reports").symlink_to(store.root / "versions")
    with pytest.raises(InvalidData, match="inside the store"):
        write_text(store.root / "reports" / "y.txt", "x")


def test_a_dead_writer_s_staging_file_is_removed_and_a_live_one_s_kept(tmp_path):
    dead = tmp_path / f"{STAGE_PREFIX}999999999-0123456789ab-x.csv"
    live = tmp_path / f"{STAGE_PREFIX}{os.getppid()}-0123456789ab-x.csv"
    dead.write_text("half")
    live.write_text("being written")
    write_text(tmp_path / "x.csv", "whole")
    assert not dead.exists() and live.exists()


# -- folders ------------------------------------------------------------------------------


def _files(folder):
    return sorted(p.name for p in folder.iterdir())


def test_a_new_folder_appears_whole_with_its_mark(tmp_path):
    with OutputFolder(tmp_path / "out", "export") as folder:
        write_text(folder.file("a.txt"), "a")
        assert not (tmp_path / "out").exists()  # staged beside it until the end
        folder.write("b.txt", lambda tmp: tmp.write_text("b"))
    assert _files(tmp_path) == ["out"] and _files(tmp_path / "out") == [MARK, "a.txt", "b.txt"]
    mark = json.loads((tmp_path / "out" / MARK).read_text())
    assert mark == {"irpo-data": "export", "files": ["a.txt", "b.txt"]}


@pytest.mark.parametrize("existing", [False, True])
def test_a_failure_midway_leaves_nothing_visible(tmp_path, existing):
    out = tmp_path / "out"
    if existing:
        with OutputFolder(out, "page") as folder:
            folder.write("a.txt", lambda tmp: tmp.write_text("first"))
    before = {p.name: p.read_bytes() for p in out.iterdir()} if existing else None
    with pytest.raises(RuntimeError), OutputFolder(out, "page") as folder:
        folder.write("a.txt", lambda tmp: tmp.write_text("second"))
        folder.write("b.txt", lambda tmp: tmp.write_text("second"))
        raise RuntimeError("killed here")
    if existing:
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    else:
        assert list(tmp_path.iterdir()) == []


def test_a_folder_of_other_files_is_refused_unless_overwrite_and_they_are_kept(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.png").write_bytes(b"mine")
    (out / "index.html").write_text("my page")
    with pytest.raises(NameExists, match="irpo-data did not fill it .*--overwrite"):
        OutputFolder(out, "page")
    with OutputFolder(out, "page", overwrite=True) as folder:
        folder.write("index.html", lambda tmp: tmp.write_text("ours"))
        folder.write("a.png", lambda tmp: tmp.write_bytes(b"ours"))
    assert (out / "mine.png").read_bytes() == b"mine" and (out / "index.html").read_text() == "ours"
    with OutputFolder(out, "page") as folder:  # the tool's own now: drawn again, no flag
        folder.write("index.html", lambda tmp: tmp.write_text("again"))
    assert _files(out) == [MARK, "index.html", "mine.png"]  # a.png was listed, not written


def test_only_listed_files_are_replaced_without_overwrite(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, "page") as folder:
        folder.write("index.html", lambda tmp: tmp.write_text("ours"))
    (out / "b.png").write_bytes(b"the user's")
    with pytest.raises(NameExists, match="irpo-data did not write it"), \
            OutputFolder(out, "page") as folder:
        folder.write("index.html", lambda tmp: tmp.write_text("again"))
        folder.file("b.png")
    assert (out / "b.png").read_bytes() == b"the user's"
    assert (out / "index.html").read_text() == "ours"  # nothing of the refused run was kept


def test_an_export_is_not_replaced_without_overwrite(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, "export", reuse=False) as folder:
        folder.write("a", lambda tmp: tmp.write_text("1"))
    with pytest.raises(NameExists, match="holds an earlier export; .*--overwrite"):
        OutputFolder(out, "export", reuse=False)
    with pytest.raises(NameExists, match="did not fill it"):  # another kind's mark: not its own
        OutputFolder(out, "page")


@pytest.mark.parametrize("name", ["a.png", MARK])
def test_a_link_inside_a_folder_it_fills_is_refused(tmp_path, name):
    out = tmp_path / "out"
    with OutputFolder(out, "page") as folder:
        folder.write("a.png", lambda tmp: tmp.write_bytes(b"ours"))
    victim = tmp_path / "victim"
    victim.write_text("mine")
    (out / name).unlink()
    (out / name).symlink_to(victim)
    with pytest.raises((InvalidData, NameExists), match="symlink|did not fill it"), \
            OutputFolder(out, "page") as folder:
        folder.check(["a.png"])
        folder.write("a.png", lambda tmp: tmp.write_bytes(b"again"))
    assert victim.read_text() == "mine" and (out / name).is_symlink()


def test_a_folder_that_is_a_link_is_refused(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "out").symlink_to(tmp_path / "real")
    with pytest.raises(InvalidData, match="it is a symlink"):
        OutputFolder(tmp_path / "out", "page")


@pytest.mark.parametrize("name", ["../x", "a/b", MARK, f"{STAGE_PREFIX}1-x", "", "."])
def test_a_file_name_outside_the_folder_is_refused(tmp_path, name):
    with pytest.raises(InvalidData, match="not a file name"):
        OutputFolder(tmp_path / "out", "page").file(name)


def test_a_killed_writer_s_staging_folder_is_removed_by_the_next(tmp_path):
    stale = tmp_path / f"{STAGE_PREFIX}999999999-0123456789ab-out"
    stale.mkdir()
    (stale / "a").write_text("half")
    with OutputFolder(tmp_path / "out", "page") as folder:
        folder.write("a", lambda tmp: tmp.write_text("whole"))
    assert _files(tmp_path) == ["out"]
