"""The storage interface: every backend (local disk, memory, S3 on a local moto server) passes
the same tests; then what only one backend has (multipart uploads, the error lines of S3)."""

import threading
import uuid
from pathlib import Path

import pytest

from irpo_data.base import errors
from irpo_data.base.errors import InvalidData, StorageError
from irpo_data.core.storage import base
from irpo_data.core.storage.base import AlreadyExists, NoSuchObject, open_storage, storage_url
from irpo_data.core.storage.local import LocalStorage
from irpo_data.core.storage.memory import MemoryStorage


def _s3(request, tmp_path):
    bucket = request.getfixturevalue("s3_bucket")
    return open_storage(f"s3://{bucket}/some/prefix")


def _memory(request, tmp_path):
    name = f"t-{uuid.uuid4().hex[:8]}"
    request.addfinalizer(lambda: MemoryStorage.forget(name))
    return open_storage(f"memory://{name}/a-prefix")


def _local(request, tmp_path):
    return LocalStorage(tmp_path / "objects")


BACKENDS = {"local": _local, "memory": _memory, "s3": _s3}


@pytest.fixture(params=sorted(BACKENDS))
def storage(request, tmp_path):
    return BACKENDS[request.param](request, tmp_path)


# -- the conformance tests ----------------------------------------------------------------------


def test_a_created_key_reads_back_its_bytes(storage, tmp_path):
    info = storage.put_new("segments/abc.parquet", b"\x00payload\xff")
    assert storage.get("segments/abc.parquet") == b"\x00payload\xff"
    head = storage.head("segments/abc.parquet")
    assert (head.key, head.size, head.etag) == ("segments/abc.parquet", 9, info.etag)
    assert head.mtime > 0
    out = tmp_path / "out.bin"
    assert storage.get_to("segments/abc.parquet", out).etag == info.etag
    assert out.read_bytes() == b"\x00payload\xff"


def test_a_put_streams_a_local_file(storage, tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"x" * 5000)
    storage.put_new("versions/id/episodes.parquet", src)
    assert storage.get("versions/id/episodes.parquet") == b"x" * 5000


def test_create_only_refuses_a_taken_key_and_keeps_the_first_bytes(storage):
    first = storage.put_new("refs/v1", b"first")
    with pytest.raises(AlreadyExists):
        storage.put_new("refs/v1", b"second")
    assert storage.get("refs/v1") == b"first"
    assert storage.head("refs/v1").etag == first.etag


def test_put_if_match_swaps_only_from_the_etag_it_read(storage):
    old = storage.put_new("runs/run-1.json", b"one")
    new = storage.put_if_match("runs/run-1.json", b"two", old.etag)
    assert storage.get("runs/run-1.json") == b"two"
    assert new.etag != old.etag
    with pytest.raises(base.PreconditionFailed):
        storage.put_if_match("runs/run-1.json", b"three", old.etag)  # a stale read loses
    assert storage.get("runs/run-1.json") == b"two"
    with pytest.raises((NoSuchObject, base.PreconditionFailed)):
        storage.put_if_match("runs/run-9.json", b"x", old.etag)
    with pytest.raises(NoSuchObject):
        storage.get("runs/run-9.json")


def test_list_gives_the_keys_under_a_prefix_sorted(storage):
    for key in ("refs/v2", "refs/v10", "refs/policies/pi", "refsx/a", "segments/s.parquet"):
        storage.put_new(key, key.encode())
    assert [i.key for i in storage.list("refs/")] == ["refs/policies/pi", "refs/v10", "refs/v2"]
    assert [i.key for i in storage.list("refs")] == ["refs/policies/pi", "refs/v10", "refs/v2",
                                                     "refsx/a"]
    everything = storage.list()
    assert len(everything) == 5
    assert {i.key: i.size for i in everything}["segments/s.parquet"] == 18
    assert storage.list("nothing/") == []


def test_missing_keys_and_delete(storage):
    with pytest.raises(NoSuchObject):
        storage.get("refs/none")
    with pytest.raises(NoSuchObject):
        storage.head("refs/none")
    storage.put_new("refs/gone", b"x")
    storage.delete("refs/gone")
    storage.delete("refs/gone")  # twice: no error
    with pytest.raises(NoSuchObject):
        storage.get("refs/gone")
    assert storage.list("refs/") == []
    storage.put_new("refs/gone", b"again")  # a deleted key can be created anew
    assert storage.get("refs/gone") == b"again"


@pytest.mark.parametrize("key", ["", "/abs", "a//b", "../up", "a/../b", "a/./b", "a\\b",
                                 "new\nline", "trailing/"])
def test_keys_that_are_not_plain_paths_are_refused(storage, key):
    with pytest.raises(InvalidData):
        storage.put_new(key, b"x")
    with pytest.raises(InvalidData):
        storage.get(key)


@pytest.mark.parametrize("kind", ["local", "memory"])
def test_two_create_only_puts_at_once_one_wins(kind, request, tmp_path):
    """Race oracles: the local link and the memory lock (moto is no race oracle)."""
    storage = BACKENDS[kind](request, tmp_path)
    for round_ in range(20):
        key, go, won = f"refs/r{round_}", threading.Barrier(4), []

        def put(i, key=key, go=go, won=won):
            go.wait()
            try:
                storage.put_new(key, f"writer {i}".encode())
                won.append(i)
            except AlreadyExists:
                pass

        threads = [threading.Thread(target=put, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(won) == 1
        assert storage.get(key) == f"writer {won[0]}".encode()


# -- the local backend keeps the store's layout -----------------------------------------------


def test_local_keys_are_the_store_files_byte_for_byte(tmp_path):
    storage = LocalStorage(tmp_path)
    storage.put_new("refs/v1", b"a" * 64)
    assert (tmp_path / "refs" / "v1").read_bytes() == b"a" * 64
    assert [p.name for p in (tmp_path / "refs").iterdir()] == ["v1"]  # no temporary left
    (tmp_path / "refs" / ".tmp-1-abc").write_bytes(b"half")  # a writer's leftover: no key
    assert [i.key for i in storage.list()] == ["refs/v1"]


def test_local_refuses_to_read_through_a_symlink(tmp_path):
    storage = LocalStorage(tmp_path / "s")
    (tmp_path / "s").mkdir()
    (tmp_path / "secret").write_bytes(b"not the store's")
    (tmp_path / "s" / "link").symlink_to(tmp_path / "secret")
    with pytest.raises(NoSuchObject):
        storage.get("link")
    assert storage.list() == []


# -- S3: multipart uploads and its errors ----------------------------------------------------


def _small_parts(storage):
    storage.multipart_bytes, storage.part_bytes = 4096, 1024  # the test server takes 1 KiB
    return storage


def test_s3_multipart_upload_is_create_only(s3_bucket, tmp_path):
    storage = _small_parts(open_storage(f"s3://{s3_bucket}/p"))
    big = tmp_path / "big.bin"
    big.write_bytes(bytes(range(256)) * 40)  # 10 KiB: 10 parts
    storage.put_new("segments/big.parquet", big)
    assert storage.get("segments/big.parquet") == big.read_bytes()
    other = tmp_path / "other.bin"
    other.write_bytes(b"y" * 9000)
    with pytest.raises(AlreadyExists):
        storage.put_new("segments/big.parquet", other)
    assert storage.get("segments/big.parquet") == big.read_bytes()
    assert storage.uploads() == []  # the refused completion was aborted


def test_s3_multipart_upload_failing_midway_leaves_nothing(s3_bucket, tmp_path, monkeypatch):
    storage = _small_parts(open_storage(f"s3://{s3_bucket}/p"))
    big = tmp_path / "big.bin"
    big.write_bytes(b"z" * 10_000)
    real, calls = storage.client.upload_part, []

    def failing(**kw):
        calls.append(kw["PartNumber"])
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the upload
        return real(**kw)

    monkeypatch.setattr(storage.client, "upload_part", failing)
    with pytest.raises(KeyboardInterrupt):
        storage.put_new("segments/big.parquet", big)
    assert storage.list() == []
    assert storage.uploads() == []


def test_s3_an_upload_whose_writer_died_is_invisible_until_aborted(s3_bucket):
    storage = open_storage(f"s3://{s3_bucket}/p")
    storage.client.create_multipart_upload(Bucket=s3_bucket, Key="p/segments/half.parquet")
    assert storage.list() == []
    [upload] = storage.uploads()
    assert upload.key == "segments/half.parquet"
    storage.abort(upload)
    assert storage.uploads() == []


def test_s3_missing_bucket_is_one_line(s3_env):
    storage = open_storage("s3://no-such-bucket-here/p")
    with pytest.raises(errors.StoreNotFound, match="no bucket 'no-such-bucket-here'"):
        storage.list()


def test_s3_unreachable_endpoint_is_one_line(s3_env, monkeypatch):
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")  # the discard port: refused
    monkeypatch.setenv("AWS_MAX_ATTEMPTS", "1")
    storage = open_storage("s3://bucket/p")
    with pytest.raises(errors.StorageUnavailable, match="cannot reach the storage at "
                                                 "http://127.0.0.1:9") as e:
        storage.put_new("refs/v1", b"x")
    assert "\n" not in str(e.value)


def test_s3_refused_and_missing_credentials_are_one_line(s3_bucket, monkeypatch):
    from botocore.exceptions import ClientError

    storage = open_storage(f"s3://{s3_bucket}/p")

    def refuse(**kw):  # the test server takes any key; AWS answers this to a wrong one
        raise ClientError({"Error": {"Code": "InvalidAccessKeyId", "Message": "no such key"},
                           "ResponseMetadata": {"HTTPStatusCode": 403}}, "PutObject")

    monkeypatch.setattr(storage.client, "put_object", refuse)
    with pytest.raises(errors.StorageDenied, match="refused the credentials .InvalidAccessKeyId."):
        storage.put_new("refs/v1", b"x")
    for key in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.delenv(key)
    with pytest.raises(errors.StorageDenied, match="no AWS credentials"):
        open_storage(f"s3://{s3_bucket}/p").list()


def test_s3_a_server_gone_mid_read_is_one_line(s3_bucket, tmp_path, monkeypatch):
    from botocore.exceptions import ResponseStreamingError

    storage = open_storage(f"s3://{s3_bucket}/p")
    storage.put_new("segments/s.parquet", b"q" * 100)
    real = storage.client.get_object

    def cut(**kw):
        resp = real(**kw)

        def chunks(size):
            raise ResponseStreamingError(error="connection reset by peer")
            yield b""

        resp["Body"].iter_chunks = chunks
        return resp

    monkeypatch.setattr(storage.client, "get_object", cut)
    with pytest.raises(errors.StorageUnavailable, match="cannot reach"):
        storage.get_to("segments/s.parquet", tmp_path / "part")


def test_bucket_names_and_urls(s3_env):
    with pytest.raises(InvalidData, match="not an S3 bucket name"):
        open_storage("s3://Bad_Bucket/p")
    with pytest.raises(InvalidData, match="no storage serves the scheme 'ftp'"):
        open_storage("ftp://x/y")
    assert storage_url("s3://b/p") == "s3://b/p"
    assert storage_url(Path("s3://b/p")) == "s3://b/p"  # what a Path makes of it
    assert storage_url("memory://m") == "memory://m"
    assert storage_url("./irpo-store") is None and storage_url("file:///x") is None
    assert storage_url("/tmp/s3:/x") is None


def test_a_backend_that_cannot_be_imported_says_what_to_install(monkeypatch):
    monkeypatch.setitem(base.BACKENDS, "s3", "irpo_no_such_module_x:S3Storage")
    with pytest.raises(StorageError, match=r"pip install 'irpo-data\[s3\]'"):
        open_storage("s3://bucket/p")
