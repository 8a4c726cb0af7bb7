"""Loading a version for training, against two anchors measured in the same run.

    python bench/load.py [--steps 1000000] [--episode-len 1000] [--repeat 5]

Builds a store version of synthetic HalfCheetah-like episodes (obs 17 + action 6, float32),
exports it as a Minari hdf5 dataset (Minari's arrow writer is O(N^2) in episodes), then times

* ours:   ``Version.to_numpy(["obs", "action"])`` on a freshly opened version,
* minari: ``minari.load_dataset(id)`` + ``iterate_episodes()`` + ``np.concatenate`` of
          ``observations[:-1]`` and ``actions`` (how users load Minari data for BC),
* copy:   ``numpy.copy`` of the same obs and action arrays (memory speed),

each the best of ``--repeat`` runs, and prints the ratios (targets: minari/ours >= 20,
copy/ours >= 0.5). Every read is verified (:mod:`irpo_data.core.segments`): a warm one checks
stamps; it also prints what a read costs in a new process (stamps read from disk) and the very
first read (the segment hashed, its Arrow copy made and hashed), as multiples of a warm read.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import best_of  # bench/ is on sys.path when run as a script

import irpo_data
from irpo_data import Episode
from irpo_data.core.segments import forget_checks
from irpo_data.interop.minari import export_minari


def synthetic_episodes(steps: int, length: int, seed: int = 0) -> list[Episode]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(steps // length):
        term = np.zeros(length, bool)
        out.append(Episode(
            obs=rng.standard_normal((length + 1, 17), dtype=np.float32),
            action=rng.uniform(-1, 1, (length, 6)).astype(np.float32),
            reward=rng.standard_normal(length, dtype=np.float32),
            terminated=term,
            truncated=np.arange(length) == length - 1,
            success=bool(i % 2),
        ))
    return out


def load_minari(dataset_id: str) -> dict[str, np.ndarray]:
    import minari

    ds = minari.load_dataset(dataset_id)
    obs, act = [], []
    for ep in ds.iterate_episodes():
        obs.append(ep.observations[:-1])
        act.append(ep.actions)
    return {"obs": np.concatenate(obs), "action": np.concatenate(act)}


def diagnose(store: irpo_data.Store, v: irpo_data.Version, repeat: int) -> None:
    """to_numpy's stages, each as a fraction of one whole to_numpy call."""
    from irpo_data.core.schema import column_to_numpy

    seg = v.episodes().column("segment")[0].as_py()
    table = store.segment_table(seg)
    whole = best_of(lambda: store.get(v.id).to_numpy(["obs", "action"]), repeat)
    parts = {
        "open version + read episodes.parquet": lambda: store.get(v.id).episodes(),
        "Store.segment_table (memory map)": lambda: store.segment_table(seg),
        "column_to_numpy obs+action": lambda: [column_to_numpy(table.column(c), v.spec[c])
                                               for c in ("obs", "action")],
        "  of which ChunkedArray.combine_chunks": lambda: [table.column(c).combine_chunks()
                                                           for c in ("obs", "action")],
        "copy of the mapped columns (np.copy)": lambda: [
            np.copy(column_to_numpy(table.column(c).chunk(0), v.spec[c]))
            for c in ("obs", "action")],
    }
    for what, fn in parts.items():
        print(f"  {what:40s} {best_of(fn, repeat) / whole:5.2f} of to_numpy")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000,
                    help="env steps of the synthetic version, in whole episodes "
                    "(default: %(default)s)")
    ap.add_argument("--episode-len", type=int, default=1000,
                    help="steps per synthetic episode (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=5,
                    help="timed runs of each read, the best counts; Minari's read runs half as "
                    "many (default: %(default)s)")
    ap.add_argument("--diagnose", action="store_true",
                    help="also print where to_numpy's time goes, as fractions of it")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari")
        store = irpo_data.init_store(tmp / "store")
        t0 = time.perf_counter()
        v = store.ingest(synthetic_episodes(args.steps, args.episode_len), task="halfcheetah",
                         op="bench")
        t_ingest = time.perf_counter() - t0
        t0 = time.perf_counter()
        export_minari(v, "bench/load-v0", backend="hdf5")
        t_export = time.perf_counter() - t0
        print(f"{v.manifest['steps']} steps in {len(v)} episodes "
              f"(ingest {t_ingest:.1f} s, export to Minari hdf5 {t_export:.1f} s)")

        ours = store.get(v.id).to_numpy(["obs", "action"])
        theirs = load_minari("bench/load-v0")
        for k in ("obs", "action"):
            if ours[k].tobytes() != theirs[k].tobytes():
                raise SystemExit(f"{k} differs between the store and the Minari copy")

        # ours and copy interleaved, so that a busy machine slows both alike
        t_ours, t_copy = np.inf, np.inf
        for _ in range(args.repeat):
            t_ours = min(t_ours, best_of(lambda: store.get(v.id).to_numpy(["obs", "action"]), 1))
            copy = lambda: (np.copy(ours["obs"]), np.copy(ours["action"]))  # noqa: E731
            t_copy = min(t_copy, best_of(copy, 1))
        t_minari = best_of(lambda: load_minari("bench/load-v0"), max(1, args.repeat // 2))
        if args.diagnose:
            diagnose(store, v, args.repeat)
        load = lambda: store.get(v.id).to_numpy(["obs", "action"])  # noqa: E731
        t_new_process = np.inf
        for _ in range(args.repeat):
            forget_checks()
            t_new_process = min(t_new_process, best_of(load, 1))
        store.gc(drop_cache=True)
        forget_checks()
        t_first = best_of(load, 1)

    mb = (ours["obs"].nbytes + ours["action"].nbytes) / 1e6
    print(f"arrays: {mb:.0f} MB (obs {ours['obs'].shape}, action {ours['action'].shape})")
    print(f"to_numpy vs Minari load+iterate+concatenate: {t_minari / t_ours:6.1f}x faster"
          f"  (target >= 20x: {'ok' if t_minari / t_ours >= 20 else 'MISSED'})")
    print(f"to_numpy vs numpy.copy of the same bytes:    {t_copy / t_ours:6.2f}x of memcpy speed"
          f"  (target >= 0.5x: {'ok' if t_copy / t_ours >= 0.5 else 'MISSED'})")
    print(f"a new process on a warm store (stamps from disk): {t_new_process / t_ours:5.2f}x "
          "a warm read")
    print(f"first read (segment hashed, Arrow copy made and hashed): {t_first / t_ours:5.1f}x "
          f"a warm read, {t_copy / t_first:.2f}x of memcpy speed")


if __name__ == "__main__":
    main()
