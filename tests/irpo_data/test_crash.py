"""Writers killed with SIGKILL at random points, and writers running at the same time."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import irpo_data

REPO = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent("""
    import sys
    import irpo_data
    from tests.factories import reach_version
    store = irpo_data.open_store(sys.argv[1])
    seed = int(sys.argv[2])
    for i in range(int(sys.argv[3])):
        v = reach_version(store, [(k % 4096, 20 + k % 30) for k in range(200)], seed=seed + i)
        if i % 2:
            store.boost(v.id, v.id)
        print(v.name, flush=True)
""")


def _writer(store_root: Path, seed: int, count: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", WRITER, str(store_root), str(seed), str(count)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def _check_every_version(store: irpo_data.Store) -> None:
    report = store.verify()
    assert report.ok, report.problems
    for v in store.list_versions():
        arrays = v.to_numpy(["action"])
        assert arrays["action"].shape[0] == v.manifest["steps"]


def test_sigkill_at_random_points_leaves_the_store_whole(store):
    rng = random.Random(1234)
    for seed in range(6):
        proc = _writer(store.root, seed * 100, 50)
        time.sleep(rng.uniform(0.6, 2.0))  # past the interpreter start, inside some write
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _check_every_version(store)
    committed = {v.id for v in store.list_versions()}
    store.gc()
    assert store.verify().leftovers == []
    assert {v.id for v in store.list_versions()} == committed
    _check_every_version(store)


def test_two_concurrent_imports_both_land_with_distinct_names(store):
    procs = [_writer(store.root, seed, 3) for seed in (1000, 2000)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    names = [n for out, _ in outs for n in out.split()]
    assert len(names) == 6 and len(set(names)) == 6
    # both writers' boosts landed too, each with its own name
    assert len(store.refs()) == 6 + 2 * 1
    _check_every_version(store)


def test_a_lock_held_too_long_names_the_process_holding_it(store, monkeypatch):
    import subprocess
    import sys

    import pytest

    from irpo_data.base.errors import StoreLocked

    monkeypatch.setenv("IRPO_LOCK_TIMEOUT", "0.2")
    hold = ("import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); time.sleep(30)")
    holder = subprocess.Popen([sys.executable, "-c", hold, str(store.root / "lock")],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StoreLocked, match=rf"\(pid {holder.pid}\).*0\.2 s"):
            store.ingest([_tiny()], task="reach", op="test")
    finally:
        holder.kill()
        holder.wait()
    assert store.list_versions() == []
    store.ingest([_tiny()], task="reach", op="test")  # the holder is gone: the lock is free


def _tiny():
    from tests.factories import goal_episode, reach_cell_goal

    return goal_episode(reach_cell_goal(3), 4)


def test_sigkill_mid_ingest_of_many_steps(store):
    big = textwrap.dedent("""
        import sys, numpy as np, irpo_data
        from tests.factories import flat_episode
        store = irpo_data.open_store(sys.argv[1])
        for i in range(20):
            store.ingest([flat_episode(5000, seed=i * 10 + k) for k in range(10)],
                         task="halfcheetah", op="test")
    """)
    proc = subprocess.Popen([sys.executable, "-c", big, str(store.root)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    time.sleep(2.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _check_every_version(store)
    store.gc()
    assert store.verify().leftovers == []
    _check_every_version(store)
