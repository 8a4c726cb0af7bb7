"""The Arrow copy of a segment is read only as the store made it: one replaced by other steps,
with a sidecar that vouches for it, is made again from the verified segment (so ``to_numpy``
and the exports give the pinned rewards, as ``sql`` does), and ``verify`` compares every copy
with its segment's content and names one that differs."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.ipc as ipc
import pytest

from irpo_data.base import fsutil
from irpo_data.core.segments import forget_checks
from tests.factories import reach_version


@pytest.fixture
def pinned(store):
    v = reach_version(store, [(1, 40), (2, 30), (3, 20)])
    v.to_numpy(["reward"])  # the Arrow copy is made, with its stamp
    return store, v, float(v.to_numpy(["reward"])["reward"].sum())


def _poison(store, v) -> float:
    """Replace v's Arrow copy by one whose rewards are -1000 times the stored ones, with a
    sidecar recording the new copy's own checksum (what an attacker who read the format
    writes). Returns the poisoned reward sum."""
    (seg,) = v.manifest["segments"]
    cache = store.cache_path(seg)
    table = ipc.open_file(pa.memory_map(str(cache))).read_all()
    at = table.schema.get_field_index("reward")
    fake = table.set_column(at, table.schema.field(at),
                            pc.multiply(table.column(at), pa.scalar(-1000.0, pa.float32())))
    tmp = cache.with_name("forged.arrow")
    with pa.OSFile(str(tmp), "wb") as sink, ipc.new_file(sink, fake.schema) as writer:
        writer.write_table(fake)
    os.replace(tmp, cache)
    side = cache.with_name(cache.name + ".json")
    side.write_text(json.dumps({"segment": seg, "sha256": fsutil.sha256_file(cache)}))
    return float(np.asarray(fake.column("reward")).sum())


@pytest.mark.parametrize("fresh_process", [False, True])
def test_a_replaced_copy_with_a_consistent_sidecar_is_never_served(pinned, tmp_path,
                                                                   fresh_process):
    store, v, want = pinned
    poisoned = _poison(store, v)
    assert poisoned != want
    if fresh_process:
        forget_checks()  # as a new process: the stamps on disk are all it knows
    assert float(store.get(v.id).to_numpy(["reward"])["reward"].sum()) == want
    sql = store.sql(f"SELECT sum(reward) AS r FROM {v.name}.steps").column("r").to_pylist()
    assert sql == [want]
    assert store.verify().ok  # the copy was made again from the verified segment


def test_the_exports_read_the_pinned_rewards_past_a_replaced_copy(pinned, tmp_path,
                                                                    monkeypatch):
    import pyarrow.parquet as pq

    store, v, want = pinned
    _poison(store, v)
    store.export_parquet(v.id, tmp_path / "pq")
    steps = pq.read_table(tmp_path / "pq" / "steps.parquet")
    assert float(np.asarray(steps.column("reward")).sum()) == want

    _poison(store, v)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    store.export_minari(v.id, "test/poison-v0", backend="hdf5")
    import minari

    dataset = minari.load_dataset("test/poison-v0")
    got = sum(float(np.sum(ep.rewards)) for ep in dataset.iterate_episodes())
    assert got == pytest.approx(want, rel=0, abs=1e-3)


def test_verify_names_a_replaced_copy_even_when_its_stamp_was_forged_too(pinned):
    """An attacker who also writes the copy's stamp gets it past a warm read's stat; verify
    compares content, names it, and drops the stamp, so the next read makes it again."""
    store, v, want = pinned
    poisoned = _poison(store, v)
    (seg,) = v.manifest["segments"]
    cache = store.cache_path(seg)
    store.checks.remember(cache, fsutil.sha256_file(cache))  # the forged stamp
    problems = store.verify().problems
    assert [p for p in problems if p.startswith(f"cache/{seg}.arrow: does not hold its "
                                                "segment's steps")], problems
    assert poisoned != want
    assert float(store.get(v.id).to_numpy(["reward"])["reward"].sum()) == want
    assert store.verify().ok


def test_a_copy_made_from_another_segment_or_without_a_sidecar_is_made_again(pinned):
    store, v, want = pinned
    (seg,) = v.manifest["segments"]
    cache = store.cache_path(seg)
    side = cache.with_name(cache.name + ".json")
    side.write_text(json.dumps({"segment": "0" * 64, "sha256": fsutil.sha256_file(cache)}))
    assert any("names another segment" in p for p in store.verify().problems)
    assert float(store.get(v.id).to_numpy(["reward"])["reward"].sum()) == want
    assert store.verify().ok


def test_a_warm_read_still_costs_a_stat(pinned, monkeypatch):
    """The check does not hash a copy this store made and stamped (after the racy margin)."""
    import time

    store, v, want = pinned
    time.sleep(0.15)
    store.get(v.id).to_numpy(["reward"])  # the stamp is now beyond the racy margin
    calls = []
    real = fsutil.sha256_file
    monkeypatch.setattr(fsutil, "sha256_file", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert float(store.get(v.id).to_numpy(["reward"])["reward"].sum()) == want
    assert calls == []
