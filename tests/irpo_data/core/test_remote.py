"""A store on object storage: the same ids as a local store, whole versions only after any crash,
exact races between writers (memory backend), verified reads, and the unsafe-server refusal."""

import os
import signal
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

import irpo_data
from irpo_data.base.errors import (
    Corrupted,
    NameExists,
    StorageError,
    StoreNotFound,
    UnsafeStorage,
)
from irpo_data.core import segments
from irpo_data.core.remote import Remote
from irpo_data.core.storage.base import open_storage
from irpo_data.core.storage.memory import MemoryStorage
from irpo_data.interop.parquet import export_parquet
from tests.factories import reach_version

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    """Each test's caches under its own folder (never ~/.cache)."""
    monkeypatch.setenv("IRPO_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def memory_url():
    name = f"m-{uuid.uuid4().hex[:10]}"
    yield f"memory://{name}/store"
    MemoryStorage.forget(name)


def machine(url: str, folder: Path, storage=None) -> irpo_data.Store:
    """The store at ``url`` as another machine sees it: its own cache, read afresh."""
    remote = Remote(storage or open_storage(url), folder)
    remote.pull()
    return irpo_data.Store(remote.root, remote)


# -- the same operations, the same ids ---------------------------------------------------------


def test_ops_on_s3_give_the_ids_of_the_same_ops_on_a_local_store(s3_bucket, tmp_path):
    source = reach_version(irpo_data.init_store(tmp_path / "source"), [(0, 3), (17, 5), (40, 2)])
    export_parquet(source, tmp_path / "exported")
    url = f"s3://{s3_bucket}/team/demos"
    seen = {}
    for where in (tmp_path / "local", url):
        s = irpo_data.init_store(where)
        a = s.import_parquet(tmp_path / "exported", task="reach")
        b = reach_version(s, [(0, 2), (17, 9), (5, 4)], seed=7)
        c = s.boost(a, b)
        d = s.filter(c, "length < 5", name="short")
        s.tag(c, "best")
        rows = s.sql("SELECT goal_key, length FROM best.episodes ORDER BY 1, 2").to_pylist()
        report = s.verify()
        again = s.boost(a, b)  # the same content: nothing new written, the names it has
        seen[str(where)] = ([(v.id, v.name) for v in (a, b, c, d)], rows, report.problems,
                            report.leftovers, s.gc(grace=0).removed, again.reused,
                            again.names, s.refs())
    local, remote = seen.values()
    assert remote == local
    assert local[2:5] == ([], [], [])
    other = machine(url, tmp_path / "machine-b")  # a second machine reads the same bytes
    mine = irpo_data.open_store(tmp_path / "local").get("best").to_numpy(["obs", "action"])
    theirs = other.get("best").to_numpy(["obs", "action"])
    assert mine.keys() == theirs.keys()
    assert all(np.array_equal(mine[k], theirs[k]) for k in mine)
    assert other.log("short")[0]["id"] == local[0][3][0]


def test_bc_on_s3_gives_the_policy_id_of_bc_on_a_local_store(s3_bucket, tmp_path):
    from irpo_train.loop.train import train_bc_on
    from tests.factories import goal_episode, reach_cell_goal

    demos = [goal_episode(reach_cell_goal(c), n, seed=c, obs_dim=6, action_dim=3)
             for c, n in ((0, 6), (17, 5), (40, 7))]
    ids = []
    for where in (tmp_path / "local", f"s3://{s3_bucket}/p"):
        s = irpo_data.init_store(where)
        v = s.ingest(demos, task="reach", op="test", source="test")
        ids.append(train_bc_on(s, v.id, "reach", epochs=1, net_arch=[8], name="pi").id)
    assert ids[0] == ids[1]
    other = machine(f"s3://{s3_bucket}/p", tmp_path / "b")
    assert other.policies.get("pi").id == ids[0]


def test_the_cli_works_on_s3(s3_bucket, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from irpo_cli.app import app

    runner = CliRunner()
    url = f"s3://{s3_bucket}/cli"
    r = runner.invoke(app, ["init", url])
    assert r.exit_code == 0 and f"store ready at {url}" in r.output
    reach_version(irpo_data.open_store(url), [(0, 3), (17, 5)])
    r = runner.invoke(app, ["list", "--store", url, "--format", "csv"])
    assert r.exit_code == 0 and r.output.count("\n") == 2 and "[v1]," in r.output
    monkeypatch.setenv("IRPO_STORE", url)
    r = runner.invoke(app, ["tag", "v1", "first"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["sql", "SELECT count(*) AS n FROM first.episodes", "--format", "csv"])
    assert r.output.splitlines() == ["n", "2"]
    r = runner.invoke(app, ["list", "--store", f"s3://{s3_bucket}/nothing-here"])
    assert r.exit_code == 2 and "is not an irpo-data store" in r.output
    r = runner.invoke(app, ["list", "--store", "s3://no-such-bucket-x/p"])
    assert r.exit_code == 2 and "no bucket 'no-such-bucket-x'" in r.output
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")
    monkeypatch.setenv("AWS_MAX_ATTEMPTS", "1")
    r = runner.invoke(app, ["list"])
    assert r.exit_code == 12 and r.output.count("\n") == 1
    assert r.output.startswith(f"error: {url}: cannot reach the storage at http://127.0.0.1:9")


def test_init_refuses_a_prefix_that_holds_other_objects(memory_url):
    open_storage(memory_url).put_new("notes.txt", b"not a store")
    with pytest.raises(StoreNotFound, match="holds 1 objects and is not an irpo-data store"):
        irpo_data.init_store(memory_url)


def test_the_cache_folder_is_not_a_store_of_its_own(memory_url):
    s = irpo_data.init_store(memory_url)
    with pytest.raises(StoreNotFound, match=f"local cache .* open the store by its URL "
                                            f"\\({memory_url}\\)"):
        irpo_data.open_store(s.root)


# -- commits that die midway ---------------------------------------------------------------


class Crash(BaseException):
    """A writer stopped dead (what kill -9 leaves, without the process)."""


STEPS = ["segment", "episodes table", "manifest", "name"]


@pytest.mark.parametrize("step", range(len(STEPS)), ids=STEPS)
def test_a_commit_cut_at_each_step_leaves_only_whole_versions(step, memory_url, tmp_path):
    writer = irpo_data.init_store(memory_url)
    first = reach_version(writer, [(0, 3)])
    storage = writer.remote.storage
    real, puts = storage.put_new, []

    def cut(key, data):
        puts.append(key)
        if len(puts) == step + 1:
            raise Crash
        return real(key, data)

    storage.put_new = cut
    with pytest.raises(Crash):
        reach_version(writer, [(1, 4), (2, 5)], seed=9)
    assert [k.split("/")[0] for k in puts] == ["segments", "versions", "versions", "refs"][
        :step + 1]
    reader = machine(memory_url, tmp_path / "reader")
    assert [(v.id, v.names) for v in reader.list_versions()] == [(first.id, ["v1"])]
    report = reader.verify()
    assert report.problems == []
    assert len(report.leftovers) == step  # the objects up before the cut, none named
    assert reader.gc().removed == []  # younger than the grace period: kept
    removed = reader.gc(grace=0).removed
    assert len(removed) == step and all(r.startswith(memory_url + "/") for r in removed)
    assert reader.verify().leftovers == []
    assert reader.get("v1").to_numpy(["reward"])["reward"].shape == (3,)


KILLER = r"""
import os, signal, sys
import irpo_data
from irpo_data.core.storage import s3
from tests.factories import reach_version

url, step = sys.argv[1], int(sys.argv[2])
store = irpo_data.open_store(url)
store.check_writable()
puts, real = [], s3.S3Storage.put_new
def put_new(self, key, data):
    puts.append(key)
    if len(puts) == step + 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return real(self, key, data)
s3.S3Storage.put_new = put_new
if step < 0:  # a multipart upload killed after its first part
    s3.S3Storage.multipart_bytes, s3.S3Storage.part_bytes = 2048, 1024
    parts, upload = [], store.remote.storage.client.upload_part
    def upload_part(**kw):
        parts.append(kw)
        if len(parts) == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return upload(**kw)
    store.remote.storage.client.upload_part = upload_part
reach_version(store, [(1, 40), (2, 50)], seed=9)
"""


def test_kill_9_of_a_writer_on_s3_at_each_step(s3_bucket, tmp_path):
    url = f"s3://{s3_bucket}/killed"
    first = reach_version(irpo_data.init_store(url), [(0, 3)])
    env = {**os.environ, "PYTHONPATH": str(ROOT), "IRPO_CACHE_DIR": str(tmp_path / "writer")}
    for step in (-1, 0, 1, 2, 3):
        done = subprocess.run([sys.executable, "-c", KILLER, url, str(step)], env=env,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == -signal.SIGKILL, done.stderr
        reader = machine(url, tmp_path / f"reader{step}")
        assert [(v.id, v.names) for v in reader.list_versions()] == [(first.id, ["v1"])]
        assert reader.verify().problems == []
        assert len(reader.remote.storage.uploads()) == (1 if step < 0 else 0)
        reader.gc(grace=0)
        assert reader.verify().leftovers == []
        assert reader.remote.storage.uploads() == []
    keys = [i.key for i in open_storage(url).list()]
    assert sorted(k.split("/")[0] for k in keys) == ["refs", "segments", "store.json",
                                                      "versions", "versions"]


# -- two writers at the same moment ---------------------------------------------------------


def _writers(url: str, tmp_path: Path, n: int) -> list[irpo_data.Store]:
    """``n`` machines on one store whose first ref write waits for all of them."""
    gate = threading.Barrier(n)
    stores = []
    for i in range(n):
        s = machine(url, tmp_path / f"w{i}")
        real, waited = s.remote.storage.put_new, []

        def put_new(key, data, real=real, waited=waited):
            if key.startswith("refs/") and not waited:
                waited.append(key)
                gate.wait(timeout=30)
            return real(key, data)

        s.remote.storage.put_new = put_new
        stores.append(s)
    return stores


def _in_threads(work, stores):
    out = [None] * len(stores)

    def run(i):
        try:
            out[i] = work(i, stores[i])
        except Exception as e:  # noqa: BLE001 - the loser's error is the result
            out[i] = e

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(stores))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def test_two_writers_one_name_exactly_one_wins(memory_url, tmp_path):
    irpo_data.init_store(memory_url)
    stores = _writers(memory_url, tmp_path, 2)
    out = _in_threads(lambda i, s: reach_version(s, [(i, 3 + i)], seed=i, name="best"), stores)
    won = [v for v in out if isinstance(v, irpo_data.Version)]
    lost = [e for e in out if isinstance(e, NameExists)]
    assert len(won) == 1 and len(lost) == 1
    loser = stores[out.index(lost[0])]
    message = str(lost[0])
    assert "'best' was just taken by another writer" in message
    assert "the episodes are kept as version " in message
    kept, vid = message.split("kept as version ")[1].split(":")[0].split(" ")
    assert f"`irpo-data tag {kept} NAME`" in message  # a v-name of its own, so gc keeps it
    assert vid.strip("()") != won[0].id
    loser.tag(kept, "second")  # as the message says
    reader = machine(memory_url, tmp_path / "reader")
    assert reader.refs()["best"] == won[0].id and reader.refs()["second"] == vid.strip("()")
    assert reader.refs()[kept] == vid.strip("()")
    assert reader.verify().problems == []


def test_automatic_names_never_collide(memory_url, tmp_path):
    reach_version(irpo_data.init_store(memory_url), [(0, 3)])
    stores = _writers(memory_url, tmp_path, 4)
    out = _in_threads(lambda i, s: reach_version(s, [(i + 1, 3 + i)], seed=i), stores)
    assert all(isinstance(v, irpo_data.Version) for v in out), out
    assert sorted(v.name for v in out) == ["v2", "v3", "v4", "v5"]
    reader = machine(memory_url, tmp_path / "reader")
    assert {n: i for n, i in reader.refs().items() if n != "v1"} == {v.name: v.id for v in out}


def test_runs_take_the_next_free_number_and_updates_are_compared(memory_url, tmp_path):
    from irpo_train.loop import cycle

    irpo_data.init_store(memory_url)
    a, b = machine(memory_url, tmp_path / "a"), machine(memory_url, tmp_path / "b")
    record = {"config": {"task": "reach", "iterations": 1}, "status": "running",
              "created": "now", "steps": []}
    assert cycle._new_run(a, record) == "run-1"
    assert cycle._new_run(b, record) == "run-2"  # b had not seen run-1
    run = {"id": "run-1", **record, "status": "finished"}
    cycle._write(a, run)
    b.remote.pull()
    cycle._write(b, {**run, "status": "failed"})  # b read a's write: its own goes in
    with pytest.raises(StorageError, match="changed by another writer"):
        cycle._write(a, run)  # a's read is stale now: refused, nothing overwritten
    assert b'"failed"' in open_storage(memory_url).get("runs/run-1.json")


# -- reads are verified ---------------------------------------------------------------------


def test_a_damaged_object_is_refused_as_a_damaged_local_file(memory_url, tmp_path):
    local = irpo_data.init_store(tmp_path / "local")
    remote = irpo_data.init_store(memory_url)
    vl, vr = (reach_version(s, [(0, 3), (1, 4)]) for s in (local, remote))
    assert vl.id == vr.id
    [seg] = vl.manifest["segments"]
    path = local.segment_path(seg)
    good = path.read_bytes()
    bad = good[:100] + bytes([good[100] ^ 1]) + good[101:]
    path.write_bytes(bad)
    storage = open_storage(memory_url)
    key = f"segments/{seg}.parquet"
    storage.put_if_match(key, bad, storage.head(key).etag)
    segments.forget_checks()
    with pytest.raises(Corrupted) as from_local:
        local.get(vl.id).to_numpy(["reward"])
    reader = machine(memory_url, tmp_path / "reader")
    with pytest.raises(Corrupted) as from_remote:
        reader.get(vr.id).to_numpy(["reward"])
    assert str(from_remote.value) == str(from_local.value)
    assert "checksum mismatch" in str(from_remote.value)
    assert f"segments/{seg}.parquet: checksum mismatch" in reader.verify().problems
    storage.put_if_match(key, good, storage.head(key).etag)  # repaired in the store
    again = machine(memory_url, tmp_path / "reader")  # the next command, on the same cache
    assert again.get(vr.id).to_numpy(["reward"])["reward"].shape == (7,)  # fetched again


def test_a_torn_copy_in_the_cache_is_fetched_again(memory_url, tmp_path):
    v = reach_version(irpo_data.init_store(memory_url), [(0, 3), (1, 4)])
    reader = machine(memory_url, tmp_path / "reader")
    want = reader.get(v.id).to_numpy(["reward"])["reward"]
    [seg] = v.manifest["segments"]
    path = reader.segment_path(seg)
    path.write_bytes(path.read_bytes()[:50])  # a copy cut short (a crash, a full disk)
    for cached in (reader.root / "cache").glob(f"{seg}.arrow*"):
        cached.unlink()
    segments.forget_checks()
    again = machine(memory_url, tmp_path / "reader")
    assert np.array_equal(again.get(v.id).to_numpy(["reward"])["reward"], want)


def test_a_damaged_manifest_is_named_as_locally(memory_url, tmp_path):
    s = irpo_data.init_store(memory_url)
    v = reach_version(s, [(0, 3)])
    storage = open_storage(memory_url)
    key = f"versions/{v.id}/manifest.json"
    storage.put_if_match(key, b"{not json", storage.head(key).etag)
    reader = machine(memory_url, tmp_path / "reader")
    good, broken = reader.scan_versions()
    assert good == [] and [b.names for b in broken] == [("v1",)]
    assert "manifest.json is damaged (not JSON)" in broken[0].problem


# -- an unsafe server -----------------------------------------------------------------------


class Careless(MemoryStorage):
    """A server that ignores If-None-Match: a second create-only put replaces the first."""

    def put_new(self, key, data):
        with self.bucket.lock:
            return self._store(key, self._full(key), bytes(data) if not isinstance(
                data, Path) else data.read_bytes())


def test_a_server_that_accepts_a_second_create_only_put_is_refused(memory_url, tmp_path):
    name, _, prefix = memory_url.removeprefix("memory://").partition("/")
    careless = Careless(name, prefix)
    with pytest.raises(UnsafeStorage, match="accepted a second create-only put") as e:
        Remote(careless, tmp_path / "c").create()
    assert "\n" not in str(e.value)
    assert careless.list() == []  # nothing written (the probe removed its key)
    v = reach_version(irpo_data.init_store(memory_url), [(0, 3)])  # a store made on a safe one
    unsafe = machine(memory_url, tmp_path / "u", storage=Careless(name, prefix))
    assert [x.id for x in unsafe.list_versions()] == [v.id]  # reads work
    before = sorted(i.key for i in careless.list())
    with pytest.raises(UnsafeStorage):
        reach_version(unsafe, [(5, 4)])
    with pytest.raises(UnsafeStorage):
        unsafe.tag("v1", "best")
    assert sorted(i.key for i in careless.list()) == before
