"""Benchmark of ``boost`` at the paper's attitude scale, as ratios measured in one run.

Base: 10,184 episodes of ~282 steps; new: 24,924 episodes of ~125 steps (paper App. C.3.5), goals
on the 50,715-cell attitude grid. Compared against

(a) a plain-Python loop over episodes applying the operator and writing the result as a new
    dataset (what the authors' scripts do; loading the two datasets is not timed), and
(b) Minari: ``combine_datasets`` of the two, then selecting the best episode per goal into a new
    dataset (hdf5 backend). Minari writes slowly, so (b) runs at ``--minari-scale`` of the
    episodes and is compared with ``boost`` at that same scale in this run.

And ``boost`` with episodes 10× shorter (same episode counts): boost reads no steps, so its
time must not grow with episode length (target: ≤ 1.5× from 10× shorter to full length).

And, with ``--episodes N``: ``boost`` of N + N episodes of about two steps each on the attitude
grid, against reading the two episodes tables (the least a merge must do; target < 2 s and
≤ 5× that read).

    python bench/boost.py [--scale 1.0] [--minari-scale 0.05]
    python bench/boost.py --episodes 1000000
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
from _timing import best_of  # bench/ is on sys.path when run as a script

import irpo_data
from irpo_data import Episode
from irpo_data.task.card import load_task

BASE_EPISODES, BASE_LENGTH = 10_184, 282
NEW_EPISODES, NEW_LENGTH = 24_924, 125


def synthetic(n: int, mean_length: int, seed: int) -> list[Episode]:
    """Attitude-shaped episodes (obs 8 + goals 3 + 3, action 4) on random grid cells."""
    rng = np.random.default_rng(seed)
    grid = load_task("attitude").grid
    goals = grid.centers(rng.integers(0, grid.size, n)).astype(np.float32)
    lengths = np.maximum(1, rng.normal(mean_length, mean_length / 4, n).astype(int))
    total = int(lengths.sum() + n)
    obs = rng.normal(size=(total, 8)).astype(np.float32)
    ach = rng.normal(size=(total, 3)).astype(np.float32)
    act = rng.uniform(-1, 1, (total, 4)).astype(np.float32)
    eps, at = [], 0
    for g, t in zip(goals, lengths, strict=True):
        sl = slice(at, at + t + 1)
        term = np.zeros(t, bool)
        term[-1] = True
        eps.append(Episode(
            obs={"observation": obs[sl], "achieved_goal": ach[sl],
                 "desired_goal": np.broadcast_to(g, (t + 1, 3))},
            action=act[at:at + t], reward=np.full(t, -0.1, np.float32), terminated=term,
            truncated=np.zeros(t, bool), success=True,
        ))
        at += t + 1
    return eps


def make_store(root: Path, scale: float, length_scale: float) -> irpo_data.Store:
    store = irpo_data.init_store(root)
    for n, length, seed in ((BASE_EPISODES, BASE_LENGTH, 1), (NEW_EPISODES, NEW_LENGTH, 2)):
        eps = synthetic(int(n * scale), max(1, int(length * length_scale)), seed)
        store.ingest(eps, task="attitude", op="bench")
    return store


def boost_time(store: irpo_data.Store, base: str = "v1", new: str = "v2") -> float:
    """Best of 3 boosts, each a new version: f = -length - i ranks as neg_length does, but makes
    another manifest, so no run finds its result already in the store."""
    shifts = iter(range(100))
    return best_of(lambda: store.boost(base, new, f=f"sql: -length - {next(shifts)}"))


def million_store(root: Path, n: int) -> irpo_data.Store:
    """Two versions of ``n`` episodes each (about two steps, random attitude cells): rows of one
    small ingest, repeated with new uids and goals (boost reads no steps)."""
    import pyarrow as pa

    store = irpo_data.init_store(root)
    seed = store.ingest(synthetic(1000, 2, 1), task="attitude", op="bench", name="seed")
    eps, grid = seed.episodes(), load_task("attitude").grid
    rng = np.random.default_rng(0)
    for side in ("base", "new"):
        table = eps.take(pa.array(rng.integers(0, len(eps), n)))
        keys = rng.integers(0, grid.size, n)
        goals = pa.array(list(grid.centers(keys)), pa.list_(pa.float64()))
        for column, values in (("goal_key", pa.array(keys, pa.int64())), ("goal", goals),
                               ("episode_uid", pa.array([f"{side}{i:026d}" for i in range(n)]))):
            table = table.set_column(table.schema.get_field_index(column), column, values)
        store.commit(table, spec=seed.spec, task="attitude", op="bench", name=side)
    return store


def million(n: int) -> None:
    import pyarrow.parquet as pq

    tmp = Path(tempfile.mkdtemp(prefix="irpo-bench-"))
    try:
        store = million_store(tmp / "store", n)
        files = [store.get(v).folder / "episodes.parquet" for v in ("base", "new")]
        t_read = best_of(lambda: [pq.read_table(f) for f in files])
        t_boost = boost_time(store, "base", "new")
        print(f"scale: {n} + {n} episodes, attitude grid (50715 cells)")
        print(f"boost: {t_boost:.2f} s ({'under' if t_boost < 2 else 'OVER'} the 2 s target)")
        print(f"boost / reading the two episodes tables: {t_boost / t_read:.2f}x "
              f"(target <= 5x; the read took {t_read:.2f} s)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def python_loop(store: irpo_data.Store, out: Path) -> float:
    """(a): the operator episode by episode over in-memory episodes, then write the result."""
    grid = load_task("attitude").grid

    def load(name: str) -> list[dict]:
        v = store.get(name)
        arrays = v.to_numpy(["obs", "action", "reward"])
        eps = v.episodes()
        bounds = np.concatenate([[0], np.cumsum(eps.column("length").to_numpy())])
        goals = np.array(eps.column("goal").to_pylist())
        return [{k: a[s:e] for k, a in arrays.items()} | {"goal": g}
                for s, e, g in zip(bounds[:-1], bounds[1:], goals, strict=True)]

    base, new = load("v1"), load("v2")

    def run() -> None:
        cells: dict[int, list[dict]] = {}
        for ep in base:
            cells.setdefault(int(grid.goal_key(ep["goal"][None])[0]), []).append(ep)
        for ep in new:
            key = int(grid.goal_key(ep["goal"][None])[0])
            kept = cells.get(key)
            if not kept:
                cells[key] = [ep]
                continue
            worst = min(range(len(kept)), key=lambda i: -len(kept[i]["action"]))
            if -len(kept[worst]["action"]) < -len(ep["action"]):
                kept[worst] = ep
        result = [ep for eps in cells.values() for ep in eps]
        arrays = {k: np.concatenate([ep[k] for ep in result]) for k in result[0] if k != "goal"}
        np.savez(out, **arrays)

    return best_of(run, repeat=1)


def minari_select(store: irpo_data.Store, tmp: Path) -> float:
    """(b): Minari combine_datasets, then the best episode per goal into a new dataset."""
    import os

    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari")
    box = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    obs_space = gym.spaces.Dict({"achieved_goal": box, "desired_goal": box,
                                 "observation": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)})
    act_space = gym.spaces.Box(-1, 1, (4,), np.float32)

    def buffers(name: str) -> list[EpisodeBuffer]:
        return [EpisodeBuffer(id=i, observations=ep.obs, actions=ep.action, rewards=ep.reward,
                              terminations=ep.terminated, truncations=ep.truncated)
                for i, ep in enumerate(store.get(name).iter_episodes(columns=[]))]

    kwargs = {"observation_space": obs_space, "action_space": act_space, "data_format": "hdf5"}
    a = minari.create_dataset_from_buffers("bench/base-v0", buffers("v1"), **kwargs)
    b = minari.create_dataset_from_buffers("bench/new-v0", buffers("v2"), **kwargs)
    grid = load_task("attitude").grid

    def run() -> None:
        combined = minari.combine_datasets([a, b], "bench/combined-v0")
        best: dict[int, tuple[int, int]] = {}
        for ep in combined.iterate_episodes():
            key = int(grid.goal_key(ep.observations["desired_goal"][:1])[0])
            if key not in best or len(ep.actions) < best[key][1]:
                best[key] = (ep.id, len(ep.actions))
        ids = sorted(i for i, _ in best.values())
        selected = [EpisodeBuffer(id=n, observations=ep.observations, actions=ep.actions,
                                  rewards=ep.rewards, terminations=ep.terminations,
                                  truncations=ep.truncations)
                    for n, ep in enumerate(combined.iterate_episodes(ids))]
        minari.create_dataset_from_buffers("bench/selected-v0", selected, **kwargs)

    return best_of(run, repeat=1)


def main() -> None:
    warnings.filterwarnings("ignore", module="minari")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0,
                        help="fraction of episodes (default: %(default)s)")
    parser.add_argument("--minari-scale", type=float, default=0.05,
                        help="fraction of episodes for the Minari comparison (b), against boost "
                        "at that same fraction (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="only the N + N episodes run (e.g. 1000000)")
    args = parser.parse_args()
    if args.episodes is not None:
        million(args.episodes)
        return
    tmp = Path(tempfile.mkdtemp(prefix="irpo-bench-"))
    try:
        full = make_store(tmp / "full", args.scale, 1.0)
        short = make_store(tmp / "short", args.scale, 0.1)
        t_boost = boost_time(full)
        t_short = boost_time(short)
        t_loop = python_loop(full, tmp / "loop.npz")
        small = make_store(tmp / "small", args.minari_scale, 1.0)
        t_boost_small = boost_time(small)
        t_minari = minari_select(small, tmp)
        v1, v2 = full.get("v1"), full.get("v2")
        print(f"scale: base {len(v1)} episodes / {v1.manifest['steps']} steps, "
              f"new {len(v2)} / {v2.manifest['steps']} steps, grid 50715 cells")
        print(f"boost (neg_length, key goal): {t_boost:.3f} s "
              f"({'under' if t_boost < 1 else 'OVER'} the 1 s target)")
        print(f"(a) plain-Python operator + write / boost: {t_loop / t_boost:.1f}x")
        print(f"(b) Minari combine + select per goal / boost, at {args.minari_scale:g} of the "
              f"episodes: {t_minari / t_boost_small:.1f}x (target >= 100x)")
        print(f"boost with episodes 10x longer / 10x shorter: {t_boost / t_short:.2f}x "
              "(target <= 1.5x)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
