"""Benchmark of a store on S3 (moto's server on localhost) against the same store on local disk,
as ratios measured in one run.

The two stores hold the same versions, byte for byte: boost's attitude scale (base 10,184
episodes of ~282 steps, new 24,924 of ~125, as ``bench/boost.py`` makes them) and a version of
1M steps. The S3 store is the local one's files uploaded under a prefix, read through a cache.

- ``to_numpy`` of the 1M steps (obs, action, reward) from a warm cache, against the local store
  (target: at least 0.9x the local speed);
- ``boost`` of the two attitude versions (each run commits a new version: on S3 its episodes
  table, manifest and name go up), and ``sql`` over the boosted version's episodes, each with
  the store's opening (what a command pays: on S3 one listing), against the local store
  (target: at most 1.5x the local time);
- a cold first read (an empty cache: the listing, the download, the checks, the Arrow copy)
  printed beside the bare download of the same bytes with boto3, and beside the local store's
  own first read (which makes the same Arrow copy).

The server runs in its own process (``python -m moto.server``), so client and server do not
share one interpreter.

    python bench/s3_store.py [--scale 1.0]
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from boost import BASE_EPISODES, BASE_LENGTH, NEW_EPISODES, NEW_LENGTH, synthetic

import irpo_data
from irpo_data.core.segments import forget_checks
from irpo_data.core.storage.s3 import S3Storage

COLUMNS = ["obs", "action", "reward"]
MILLION_EPISODES = 3_546  # of ~282 steps: about 1M steps
SQL = ("SELECT goal_key, count(*) AS n, min(length) AS shortest, avg(\"return\") AS mean "
       "FROM boosted.episodes GROUP BY 1 ORDER BY n DESC LIMIT 20")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(port: int) -> subprocess.Popen:
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return server
        time.sleep(0.2)
    server.kill()
    raise SystemExit("moto's server did not start")


def upload(local: Path, storage: S3Storage) -> float:
    """Every data file of the local store as a key of the same path, the refs last; seconds."""
    files = [p for p in sorted(local.rglob("*")) if p.is_file() and not p.is_symlink()
             and p.relative_to(local).parts[0] not in ("cache",)
             and p.name not in ("lock", "gc.lock")]
    files.sort(key=lambda p: p.relative_to(local).parts[0] == "refs")
    t0 = time.perf_counter()
    for p in files:
        storage.put_new(p.relative_to(local).as_posix(), p)
    return time.perf_counter() - t0


def bare_download(storage: S3Storage, keys: list[str], folder: Path) -> float:
    """The same objects fetched with boto3 alone (one GET each, streamed to a file)."""
    t0 = time.perf_counter()
    for i, key in enumerate(keys):
        resp = storage.client.get_object(Bucket=storage.bucket, Key=f"{storage.prefix}/{key}")
        with open(folder / f"bare-{i}", "wb") as fh:
            for chunk in resp["Body"].iter_chunks(8 << 20):
                fh.write(chunk)
    return time.perf_counter() - t0


def interleaved(local, remote, repeat: int = 7) -> tuple[float, float]:
    """The best time of each of two calls, run in turn ``repeat`` times (a shared machine's
    load then falls on both alike)."""
    best = [float("inf"), float("inf")]
    for _ in range(repeat):
        for i, fn in enumerate((local, remote)):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="of the attitude episode counts")
    parser.add_argument("--million-episodes", type=int, default=MILLION_EPISODES,
                        help="episodes of ~282 steps in the to_numpy version (3546: about 1M "
                             "steps)")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="s3-bench-"))
    port = free_port()
    os.environ.update({"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                       "AWS_DEFAULT_REGION": "us-east-1", "AWS_EC2_METADATA_DISABLED": "true",
                       "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
                       "IRPO_CACHE_DIR": str(work / "cache")})
    server = start_server(port)
    try:
        run(work, args.scale, args.million_episodes)
    finally:
        server.kill()
        shutil.rmtree(work, ignore_errors=True)


def run(work: Path, scale: float, million_episodes: int) -> None:
    t0 = time.perf_counter()
    local = irpo_data.init_store(work / "local")
    for n, length, seed, name in ((BASE_EPISODES, BASE_LENGTH, 1, "base"),
                                  (NEW_EPISODES, NEW_LENGTH, 2, "new"),
                                  (million_episodes, BASE_LENGTH, 3, "million")):
        count = n if name == "million" else max(1, int(n * scale))
        local.ingest(synthetic(count, length, seed), task="attitude", op="bench", name=name)
    steps = {v.name: v.manifest["steps"] for v in local.list_versions()}
    print(f"scale {scale}: base {steps['base']:,} steps, new {steps['new']:,}, "
          f"million {steps['million']:,} (made in {time.perf_counter() - t0:.0f} s)")

    S3Storage.from_url("s3://bench").client.create_bucket(Bucket="bench")
    storage = S3Storage.from_url("s3://bench/store")
    seconds = upload(local.root, storage)
    size = sum(i.size for i in storage.list())
    print(f"uploaded the local store's files: {size / 1e6:.0f} MB in {seconds:.1f} s")
    url = "s3://bench/store"

    # a cold first read, beside the bare download of the same bytes
    million = local.get("million")
    keys = [f"versions/{million.id}/episodes.parquet",
            *(f"segments/{s}.parquet" for s in million.manifest["segments"])]
    nbytes = sum(storage.head(k).size for k in keys)
    t_first, t_cold, t_bare = float("inf"), float("inf"), float("inf")
    for _ in range(3):  # in turn, each from nothing: no Arrow copy, no stamps, no cache
        shutil.rmtree(local.root / "cache")
        forget_checks()
        t0 = time.perf_counter()
        local.get("million").to_numpy(COLUMNS)
        t_first = min(t_first, time.perf_counter() - t0)
        shutil.rmtree(work / "cache", ignore_errors=True)
        forget_checks()
        t0 = time.perf_counter()
        irpo_data.open_store(url).get("million").to_numpy(COLUMNS)
        t_cold = min(t_cold, time.perf_counter() - t0)
        t_bare = min(t_bare, bare_download(storage, keys, work))
    print(f"cold first read of the 1M steps ({nbytes / 1e6:.0f} MB): {t_cold:.2f} s (open, "
          f"download, sha256, Arrow copy, to_numpy); bare download of the same bytes: "
          f"{t_bare:.2f} s; the local store's first read (sha256, Arrow copy, to_numpy): "
          f"{t_first:.2f} s -> the cold read costs the local first read + "
          f"{(t_cold - t_first) / t_bare:.2f}x the bare download")

    # to_numpy from a warm cache, the two stores in turn
    remote = irpo_data.open_store(url)
    t_local, t_s3 = interleaved(lambda: local.get("million").to_numpy(COLUMNS),
                                lambda: remote.get("million").to_numpy(COLUMNS))
    print(f"to_numpy of {steps['million']:,} steps, warm: local {t_local:.3f} s, S3 {t_s3:.3f} s"
          f" -> S3 at {t_local / t_s3:.2f}x the local speed (target >= 0.9x)")

    # boost at attitude scale (each run commits a new version), with the store's opening
    for s in (local, remote):  # the segments' Arrow copies and checks, once, as for any reader
        s.get("base").to_numpy(["reward"])
        s.get("new").to_numpy(["reward"])
    shifts = iter(range(1000))

    def boost(where):
        return irpo_data.open_store(where).boost("base", "new",
                                                 f=f"sql: -length - {next(shifts)}")

    t_local, t_s3 = interleaved(lambda: boost(local.root), lambda: boost(url), repeat=3)
    print(f"boost base ↑ new ({steps['base']:,} + {steps['new']:,} steps): local {t_local:.2f} s,"
          f" S3 {t_s3:.2f} s -> {t_s3 / t_local:.2f}x the local time (target <= 1.5x)")

    # sql over the boosted version's episodes, with the store's opening
    v = local.boost("base", "new", name="boosted")
    remote_v = irpo_data.open_store(url).boost("base", "new", name="boosted")
    assert remote_v.id == v.id
    for where in (local.root, url):  # both caches warm
        irpo_data.open_store(where).sql(SQL)
    t_local, t_s3 = interleaved(lambda: irpo_data.open_store(local.root).sql(SQL),
                                lambda: irpo_data.open_store(url).sql(SQL), repeat=5)
    print(f"sql over boosted.episodes ({len(v):,} episodes; {len(remote.list_versions())} "
          f"versions in the store): local {t_local:.2f} s, S3 {t_s3:.2f} s -> "
          f"{t_s3 / t_local:.2f}x the local time (target <= 1.5x)")
    t_open_l, t_open_s = interleaved(lambda: irpo_data.open_store(local.root).list_versions(),
                                     lambda: irpo_data.open_store(url).list_versions())
    print(f"open + list (what every command pays first): local {t_open_l * 1e3:.0f} ms, "
          f"S3 {t_open_s * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
