"""Verified reads, a gc that cannot lose data, containment: a pinned id reads its own bytes or
nothing, and one damaged file leaves every other version usable."""

import json
import os

import numpy as np
import pytest

from irpo_data.base.errors import Corrupted, IntegrityError, InvalidData
from irpo_data.interop.parquet import export_parquet
from tests.factories import reach_version, store_files

COLUMNS = ["obs", "action", "reward"]


@pytest.fixture
def two(store):
    a = reach_version(store, [(1, 4), (2, 3)])
    b = reach_version(store, [(2, 2), (5, 3)], seed=10)
    return store, a, b


def _arrays(store, ref):
    return store.get(ref).to_numpy(COLUMNS)


def _same(x, y):
    assert x.keys() == y.keys()
    for k in x:
        np.testing.assert_array_equal(x[k], y[k])


def _flip(path, offset=None):
    data = bytearray(path.read_bytes())
    i = len(data) // 2 if offset is None else offset
    data[i] ^= 0x01
    path.write_bytes(bytes(data))  # in place: same size, same inode


def _segment(v):
    (seg,) = v.manifest["segments"]
    return v.store.segment_path(seg)


def test_a_flipped_byte_in_a_segment_is_never_returned(two, tmp_path):
    store, a, b = two
    good_b = _arrays(store, "v2")
    _arrays(store, "v1")  # a warm cache and a stamp: the check must still see the change
    _flip(_segment(a))
    for read in (lambda: store.get("v1").to_numpy(["action"]),
                 lambda: store.sql("SELECT count(*) FROM v1.steps", warn=lambda line: None),
                 lambda: export_parquet(store.get("v1"), tmp_path / "out")):
        with pytest.raises(Corrupted, match=r"segments/.*\.parquet is damaged.*used by v1"):
            read()
    assert not (tmp_path / "out").exists()
    _same(_arrays(store, "v2"), good_b)  # the other version reads the same bytes
    good, broken = store.scan_versions()  # changed since its last check: listed as broken
    assert [v.id for v in good] == [b.id] and [x.id for x in broken] == [a.id]
    with pytest.warns(UserWarning, match="v1 is left out"):
        n = store.sql("SELECT count(*) AS n FROM v2.episodes").column("n").to_pylist()
    assert n == [2]


def test_a_damaged_arrow_copy_is_rebuilt_from_the_verified_segment(two):
    store, a, _ = two
    want = _arrays(store, "v1")
    cache = store.cache_path(a.manifest["segments"][0])
    _flip(cache, offset=cache.stat().st_size - 200)
    assert any("cache/" in p and "does not hold its segment's steps" in p
               for p in store.verify().problems)
    _same(_arrays(store, "v1"), want)
    assert store.verify().ok


def test_a_cache_is_never_made_from_damaged_bytes(two):
    store, a, _ = two
    want = _arrays(store, "v1")
    store.gc(drop_cache=True)
    seg = _segment(a)
    original = seg.read_bytes()
    _flip(seg)
    with pytest.raises(Corrupted):
        _arrays(store, "v1")
    assert not store.cache_path(a.manifest["segments"][0]).exists()
    seg.write_bytes(original)  # restored: reads and verify agree again
    _same(_arrays(store, "v1"), want)
    assert store.verify().ok


def test_an_episodes_table_pointing_at_other_rows_is_refused(two):
    store, a, b = two
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = a.folder / "episodes.parquet"
    eps = pq.read_table(path)
    eps = eps.set_column(eps.schema.get_field_index("row_start"), "row_start",
                         pa.array([0, 0], pa.int64()))
    pq.write_table(eps, path)
    with pytest.raises(Corrupted, match="episodes.parquet is damaged"):
        store.get("v1").to_numpy(["action"])
    with pytest.warns(UserWarning, match="v1 is left out of sql"), pytest.raises(Corrupted):
        store.sql("SELECT * FROM v1.episodes")
    assert any("episodes.parquet: checksum mismatch" in p for p in store.verify().problems)
    _arrays(store, "v2")


@pytest.mark.parametrize("damage", ["empty", "list", "truncated", "edited", "missing"])
def test_a_damaged_manifest_breaks_only_its_version_and_stops_gc(two, damage):
    store, a, b = two
    want_b = _arrays(store, "v2")
    path = a.folder / "manifest.json"
    text = path.read_text()
    if damage == "missing":
        path.unlink()
    else:
        path.write_text({"empty": "", "list": "[1, 2]", "truncated": text[: len(text) // 2],
                         "edited": text.replace('"reach"', '"attitude"')}[damage])
    report = store.verify()
    assert not report.ok
    if damage != "missing":  # a missing manifest: the ref names nothing, so the ref is damaged
        assert any(p.startswith(f"versions/{a.id}/manifest.json") for p in report.problems)
    before = store_files(store)
    with pytest.raises(IntegrityError, match="gc removed nothing"):
        store.gc()
    assert store_files(store) == before and _segment(a).exists()
    good, broken = store.scan_versions()
    assert [v.id for v in good] == [b.id] and [x.id for x in broken] == ([] if damage ==
                                                                          "missing" else [a.id])
    _same(_arrays(store, "v2"), want_b)
    with pytest.warns(UserWarning, match="v1 is left out of sql"):
        n = store.sql("SELECT count(*) AS n FROM v2.steps").column("n").to_pylist()
    assert n == [5]


def test_a_missing_episodes_table_is_shown_as_broken(two):
    store, a, _ = two
    (a.folder / "episodes.parquet").unlink()
    good, broken = store.scan_versions()
    assert [x.id for x in broken] == [a.id] and "missing" in broken[0].problem
    with pytest.raises(IntegrityError):
        store.gc()
    with pytest.warns(UserWarning):
        with pytest.raises(Corrupted, match="v1 cannot be queried"):
            store.sql("SELECT * FROM v1.episodes")


def test_gc_never_follows_or_renames_a_symlink(two, tmp_path):
    store, a, _ = two
    target = tmp_path / "precious"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    link = store.root / "versions" / "somewhere"
    link.symlink_to(target)
    (store.root / "cache" / "x.arrow").symlink_to(target / "keep.txt")
    for _ in range(2):
        result = store.gc()
        assert "versions/somewhere" in result.symlinks and "cache/x.arrow" in result.symlinks
        assert link.is_symlink() and (target / "keep.txt").read_text() == "mine"
    assert any("versions/somewhere: a symlink" in p for p in store.verify().problems)


def test_a_segment_symlinked_out_of_the_store_is_refused(two, tmp_path):
    store, a, _ = two
    seg = _segment(a)
    outside = tmp_path / "outside.parquet"
    outside.write_bytes(seg.read_bytes())
    seg.unlink()
    seg.symlink_to(outside)
    store.gc(drop_cache=True)
    with pytest.raises(Corrupted, match="symlink"):
        _arrays(store, "v1")


def test_a_version_folder_outside_the_store_is_refused(two, tmp_path):
    store, a, _ = two
    moved = tmp_path / "moved"
    os.replace(a.folder, moved)
    a.folder.symlink_to(moved)
    with pytest.raises(Corrupted, match="outside the store|symlink"):
        store.get("v1").episodes()


def test_outputs_inside_the_store_are_refused(two):
    store, a, _ = two
    before = store_files(store)
    for target in (store.root / "segments", store.root / "x", store.root):
        with pytest.raises(InvalidData, match="inside the store"):
            store.export_parquet("v1", target)
    with pytest.raises(InvalidData, match="inside the store"):
        store.plot_coverage("v1", store.root / "versions" / "c.png")
    assert store_files(store) == before


def test_verify_reports_every_kind_of_damage_without_crashing(two):
    store, a, b = two
    (a.folder / "manifest.json").write_text("[]")
    (store.root / "refs" / "junk").write_text("not an id")
    _flip(_segment(b))
    (store.root / "refs" / "policies" / "p").write_text("x")
    report = store.verify()
    text = "\n".join(report.problems)
    for expected in ("manifest.json: a JSON list", "refs/junk: does not hold a version id",
                     "checksum mismatch", "refs/policies/p: does not hold a policy id"):
        assert expected in text


def test_a_restored_segment_is_used_again(two):
    store, a, _ = two
    seg = _segment(a)
    original = seg.read_bytes()
    seg.unlink()
    with pytest.raises(Corrupted, match="missing"):
        store.get("v1").to_numpy(["action"])
    seg.write_bytes(original)
    assert store.get("v1").to_numpy(["action"])["action"].shape == (7, 4)


def test_reads_check_again_after_a_change_in_the_same_tick(two):
    """A stamp taken right after a file changed is not trusted (git's racily clean case)."""
    store, a, _ = two
    seg = _segment(a)
    store.segments.verified(a.manifest["segments"][0])
    st = seg.stat()
    _flip(seg)
    os.utime(seg, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size, inode and mtime
    with pytest.raises(Corrupted):
        store.segments.verified(a.manifest["segments"][0])


def test_the_stamps_are_hints_not_trust(two):
    """A stamp file edited to claim any checksum changes nothing: the name is the checksum."""
    store, a, _ = two
    sha = a.manifest["segments"][0]
    store.segments.verified(sha)
    for stamp in (store.root / "cache" / "checked").glob("segments~*"):
        record = json.loads(stamp.read_text())
        record["sha256"] = "0" * 64
        stamp.write_text(json.dumps(record))
    _flip(_segment(a))
    with pytest.raises(Corrupted):
        store.segments.verified(sha)


def test_log_names_a_damaged_ancestor_instead_of_crashing(two):
    store, a, b = two
    v = store.boost(a, b)
    (a.folder / "manifest.json").write_text("[]")
    kinds = {e["id"]: e["kind"] for e in store.log(v)}
    assert kinds == {v.id: "version", a.id: "damaged", b.id: "version"}
