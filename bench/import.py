"""Import throughput (steps/s) against Minari's own reading of the same data, in the same run.

    python bench/import.py [--steps 1000000] [--episode-len 1000] [--arrow-steps 100000]

Writes synthetic HalfCheetah-like data (obs 17, action 6, float32) three ways: a Minari hdf5
dataset (``minari.create_dataset_from_buffers``), the same steps as a D4RL HDF5 file, and a
smaller Minari arrow dataset (Minari's arrow writer is O(N^2) in episodes). Then times

* ``import_minari`` (hdf5 and arrow) and ``import_d4rl``: read, validate, write one segment and
  commit one version,
* Minari: ``minari.load_dataset`` + ``iterate_episodes()`` touching every episode's arrays,

and prints each import's throughput as a ratio to Minari's reading throughput of the same data
(above 1: importing into the store, writes included, is faster than Minari only reading it).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
from _timing import best_of  # bench/ is on sys.path when run as a script

import irpo_data
from irpo_data.interop.d4rl import import_d4rl, read_d4rl, split_episodes
from irpo_data.interop.minari import import_minari, read_episodes, resolve_dataset


def synthetic(steps: int, length: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps // length):
        out.append({
            "observations": rng.standard_normal((length + 1, 17), dtype=np.float32),
            "actions": rng.uniform(-1, 1, (length, 6)).astype(np.float32),
            "rewards": rng.standard_normal(length, dtype=np.float32),
            "terminations": np.zeros(length, bool),
            "truncations": np.arange(length) == length - 1,
        })
    return out


def write_minari(dataset_id: str, episodes: list[dict], backend: str) -> None:
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    box = gym.spaces.Box(-np.inf, np.inf, (17,), np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id, [EpisodeBuffer(**ep) for ep in episodes], observation_space=box,
            action_space=gym.spaces.Box(-1, 1, (6,), np.float32), data_format=backend,
        )


def write_d4rl(path: Path, episodes: list[dict]) -> None:
    """The same steps in D4RL's flat layout, with next_observations and timeouts."""
    with h5py.File(path, "w") as f:
        f["observations"] = np.concatenate([ep["observations"][:-1] for ep in episodes])
        f["next_observations"] = np.concatenate([ep["observations"][1:] for ep in episodes])
        f["actions"] = np.concatenate([ep["actions"] for ep in episodes])
        f["rewards"] = np.concatenate([ep["rewards"] for ep in episodes])
        f["terminals"] = np.concatenate([ep["terminations"] for ep in episodes])
        f["timeouts"] = np.concatenate([ep["truncations"] for ep in episodes])


def minari_read(dataset_id: str) -> int:
    import minari

    steps = 0
    for ep in minari.load_dataset(dataset_id).iterate_episodes():
        steps += len(ep.actions)  # get_episodes has read every array already
    return steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000,
                    help="env steps of the synthetic hdf5 and D4RL data, in whole episodes "
                    "(default: %(default)s)")
    ap.add_argument("--episode-len", type=int, default=1000,
                    help="steps per synthetic episode (default: %(default)s)")
    ap.add_argument("--arrow-steps", type=int, default=100_000,
                    help="env steps of the smaller Minari arrow dataset, in whole episodes "
                    "(default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="timed runs of each read and import; the best counts "
                    "(default: %(default)s)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari")
        episodes = synthetic(args.steps, args.episode_len)
        steps = sum(len(ep["actions"]) for ep in episodes)
        write_minari("bench/hdf5-v0", episodes, "hdf5")
        write_d4rl(tmp / "d4rl.hdf5", episodes)
        small = episodes[: max(1, args.arrow_steps // args.episode_len)]
        small_steps = sum(len(ep["actions"]) for ep in small)
        write_minari("bench/arrow-v0", small, "arrow")
        del episodes
        store = irpo_data.init_store(tmp / "store")
        r = args.repeat

        t_read_hdf5 = best_of(lambda: minari_read("bench/hdf5-v0"), r)
        t_read_arrow = best_of(lambda: minari_read("bench/arrow-v0"), r)
        hdf5_data, arrow_data = (resolve_dataset(f"bench/{b}-v0")[0] for b in ("hdf5", "arrow"))
        t_ours_hdf5 = best_of(lambda: read_episodes(hdf5_data), r)
        t_ours_arrow = best_of(lambda: read_episodes(arrow_data), r)
        t_ours_d4rl = best_of(lambda: split_episodes(read_d4rl(tmp / "d4rl.hdf5")[0]), r)
        t_minari = best_of(lambda: import_minari(store, "bench/hdf5-v0"), r)
        t_arrow = best_of(lambda: import_minari(store, "bench/arrow-v0"), r)
        t_d4rl = best_of(lambda: import_d4rl(store, tmp / "d4rl.hdf5"), r)

    def line(what: str, n: int, t: float, t_ref: float) -> None:
        print(f"{what:34s} {n / t / 1e6:6.2f} M steps/s   {t_ref / t:5.2f}x Minari's reading")

    print(f"{steps} steps in {steps // args.episode_len} episodes of {args.episode_len} "
          f"(arrow: {small_steps} steps); best of {r}")
    print(f"{'Minari load+iterate, hdf5':34s} {steps / t_read_hdf5 / 1e6:6.2f} M steps/s")
    print(f"{'Minari load+iterate, arrow':34s} {small_steps / t_read_arrow / 1e6:6.2f} M steps/s")
    line("import_minari, hdf5", steps, t_minari, t_read_hdf5)
    line("import_d4rl (vs Minari hdf5)", steps, t_d4rl, t_read_hdf5)
    line("import_minari, arrow", small_steps, t_arrow, t_read_arrow)
    print("reading only (the importers' readers, before Store.ingest validates and writes):")
    line("  Minari hdf5 reader", steps, t_ours_hdf5, t_read_hdf5)
    line("  Minari arrow reader", small_steps, t_ours_arrow, t_read_arrow)
    line("  D4RL reader + split (vs hdf5)", steps, t_ours_d4rl, t_read_hdf5)
    ingest = (t_minari - t_ours_hdf5) / t_minari
    print(f"Store.ingest is {100 * ingest:.0f}% of import_minari's time on hdf5")


if __name__ == "__main__":
    main()
