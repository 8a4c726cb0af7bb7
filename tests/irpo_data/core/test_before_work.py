"""Refused before the work, kept after it: a read-only store is found before anything runs, a name
taken by a second writer while the work ran leaves the result in the store under its id, and a
step column that would shadow another is refused at ingest."""

import errno
import os

import pytest

import irpo_data
from irpo_data.base.errors import InvalidData, NameExists
from tests.factories import flat_episode, reach_version


@pytest.fixture()
def store(tmp_path):
    return irpo_data.init_store(tmp_path / "s")


def test_a_version_whose_name_was_taken_during_the_work_is_kept_named_and_survives_gc(
        store, monkeypatch):
    reach_version(store, [(1, 5)])
    monkeypatch.setattr(type(store.version_refs), "check_new", _taken_under_the_lock("late"))
    with pytest.raises(NameExists) as e:
        store.ingest([flat_episode(7)], task=None, op="import", name="late")
    message = str(e.value)
    kept, vid = message.split("kept as version ")[1].split(":")[0].split()
    assert kept == "v2" and vid.strip("()") == store.get("v2").id
    assert "irpo-data tag v2 NAME" in message and "\n" not in message
    monkeypatch.undo()
    store.gc()  # the losing writer's episodes are named: gc keeps them
    assert store.tag("v2", "late").id == vid.strip("()")
    assert len(store.get("late")) == 1


def test_a_policy_whose_name_was_taken_during_the_work_is_kept_named_and_survives_gc(
        store, monkeypatch):
    registry = store.policies
    staged = registry.staging()
    (staged / "weights.bin").write_bytes(b"w")
    monkeypatch.setattr(type(registry.refs_table), "check_new", _taken_after_first_check())
    with pytest.raises(NameExists) as e:
        registry.commit(staged, {"algo": "bc", "task": "reach"}, "pi1_0")
    kept, pid = str(e.value).split("kept as ")[1].split(":")[0].split()
    pid = pid.strip("()")
    assert kept == f"pi1_0-{pid[:8]}" and f"irpo-data tag {kept} NAME" in str(e.value)
    monkeypatch.undo()
    store.gc()
    assert (registry.root / pid / "weights.bin").read_bytes() == b"w"
    store.tag_any(kept, "pi1_0")
    assert store.policies.get("pi1_0").id == pid


def _taken_under_the_lock(taken: str):
    """A version's name is checked again, with the ref scan, under the naming lock: ``taken``
    was given meanwhile."""
    def check_new(self, name, scan=None, auto=False):
        if scan is not None and name == taken:
            raise NameExists(f"{name!r} already names something (taken meanwhile)")

    return check_new


def _taken_after_first_check():
    calls = {"n": 0}

    def check_new(self, name, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise NameExists(f"{name!r} already names something (taken meanwhile)")

    return check_new


def test_a_store_that_cannot_be_written_is_refused_before_any_work(store, monkeypatch):
    real_open = os.open
    root = str(store.root.resolve())

    def read_only(path, flags, *args, **kwargs):
        if str(os.path.realpath(path)).startswith(root) and flags & (os.O_WRONLY | os.O_RDWR):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(InvalidData, match=r"cannot write to the store .*Read-only file system"):
        store.check_writable()


@pytest.mark.parametrize("name, reads", [("obs.x", "an observation key"),
                                         ("reward", "a step column")])
def test_an_extra_step_column_that_would_shadow_another_is_refused(store, name, reads):
    ep = flat_episode(4)
    ep.extra[name] = ep.reward.copy()
    with pytest.raises(InvalidData, match=f"named '{name}', a name that reads {reads}"):
        store.ingest([ep], task=None, op="import")
    assert store.list_versions() == []
