"""Factory functions for the interop tests: small real Minari datasets (written by the minari
library itself) and D4RL-layout HDF5 files (written with h5py)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np


@dataclass
class MadeMinari:
    """What :func:`make_minari_dataset` wrote: its id, folder and the episodes as written."""

    dataset_id: str
    path: Path
    episodes: list[dict]


def make_minari_dataset(
    tmp_path: Path,
    n_episodes: int = 3,
    dict_obs: bool = False,
    backend: str = "hdf5",
    seed: int = 0,
    *,
    lengths: Sequence[int] | None = None,
    dataset_id: str | None = None,
    obs_dtype: str = "float32",
    reward_dtype: str = "float64",
    obs_dim: int = 5,
    action_dim: int = 2,
    success: bool = True,
    env_id: str | None = None,
    goal_of=None,
) -> MadeMinari:
    """A Minari dataset written by ``minari.create_dataset_from_buffers`` under
    ``$MINARI_DATASETS_PATH`` (which the caller sets, e.g. to ``tmp_path / "minari"``).

    ``success`` adds ``infos['is_success']`` (True on the last step of odd episodes);
    ``env_id`` records that env spec in the metadata without making the env; ``goal_of(i)``
    gives episode i's desired_goal (dict obs), else it is random."""
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    root = os.environ.get("MINARI_DATASETS_PATH")
    if not root or not Path(root).is_relative_to(tmp_path):
        raise RuntimeError("set MINARI_DATASETS_PATH under tmp_path before making a dataset")
    rng = np.random.default_rng(seed)
    lengths = list(lengths) if lengths is not None else list(rng.integers(1, 12, n_episodes))
    dataset_id = dataset_id or f"test/{'dict' if dict_obs else 'flat'}-{backend}-{seed}-v0"
    episodes = []
    for i, t in enumerate(lengths):
        t = int(t)
        if dict_obs:
            goal = (np.asarray(goal_of(i), obs_dtype) if goal_of is not None
                    else rng.normal(size=3).astype(obs_dtype))
            obs = {"observation": rng.normal(size=(t + 1, obs_dim)).astype(obs_dtype),
                   "achieved_goal": rng.normal(size=(t + 1, 3)).astype(obs_dtype),
                   "desired_goal": np.tile(goal, (t + 1, 1))}
        else:
            obs = rng.normal(size=(t + 1, obs_dim)).astype(obs_dtype)
        term = np.zeros(t, bool)
        term[-1] = bool(rng.integers(2))
        ep = {"observations": obs,
              "actions": rng.uniform(-1, 1, (t, action_dim)).astype(np.float32),
              "rewards": rng.normal(size=t).astype(reward_dtype),
              "terminations": term,
              "truncations": ~term & (np.arange(t) == t - 1)}
        if success:  # a list of Python bools: Minari's arrow backend cannot decode 1-D arrays
            ep["infos"] = {"is_success": [False] * t + [bool(i % 2)]}
        episodes.append(ep)
    box = lambda d: gym.spaces.Box(-np.inf, np.inf, (d,), np.dtype(obs_dtype))  # noqa: E731
    obs_space = (gym.spaces.Dict({"observation": box(obs_dim), "achieved_goal": box(3),
                                  "desired_goal": box(3)}) if dict_obs else box(obs_dim))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.create_dataset_from_buffers(
            dataset_id, [EpisodeBuffer(**ep) for ep in episodes],
            observation_space=obs_space,
            action_space=gym.spaces.Box(-1, 1, (action_dim,), np.float32),
            algorithm_name="test", author="tests", author_email="tests@example.org",
            code_permalink="https://example.org", description="synthetic",
            data_format=backend,
        )
        if env_id is not None:  # allowed: a dataset made without env has no env_spec yet
            ds.storage.update_metadata({"env_spec": gym.spec(env_id).to_json()})
    return MadeMinari(dataset_id, Path(root) / dataset_id, episodes)


def make_d4rl_file(
    tmp_path: Path,
    lengths: Sequence[int] = (5, 7, 4),
    *,
    seed: int = 0,
    ends: str = "timeout",
    unfinished: int = 0,
    timeouts: bool = True,
    next_observations: bool = True,
    goal_dim: int = 0,
    infos: bool = True,
    obs_dim: int = 4,
    action_dim: int = 2,
    name: str = "d4rl.hdf5",
    overrides: dict | None = None,
) -> Path:
    """A D4RL-layout file: episodes of ``lengths`` each ending in a timeout (``ends``
    "timeout"), a terminal ("terminal") or alternating ("mixed"), then ``unfinished`` steps of a
    trajectory with no end. ``goal_dim`` adds infos/goal (constant per episode); ``infos``
    adds infos/qpos (per step) and metadata/policy (not per step). ``overrides`` replaces
    datasets by name (e.g. to make lengths differ)."""
    rng = np.random.default_rng(seed)
    lengths = [*lengths] + ([unfinished] if unfinished else [])
    n = int(sum(lengths))
    term = np.zeros(n, bool)
    tout = np.zeros(n, bool)
    last = np.cumsum(lengths) - 1
    for i, e in enumerate(last[: len(last) - (1 if unfinished else 0)]):
        if ends == "terminal" or (ends == "mixed" and i % 2):
            term[e] = True
        else:
            tout[e] = True
    data = {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, action_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": term,
    }
    if timeouts:
        data["timeouts"] = tout
    if next_observations:
        data["next_observations"] = rng.normal(size=(n, obs_dim)).astype(np.float32)
    if goal_dim:
        data["infos/goal"] = np.repeat(rng.normal(size=(len(lengths), goal_dim)), lengths, axis=0)
    if infos:
        data["infos/qpos"] = rng.normal(size=(n, 3))
        data["metadata/policy/fc0/weight"] = rng.normal(size=(8, obs_dim))
    data.update(overrides or {})
    path = tmp_path / name
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f.create_dataset(k, data=v)
    return path
