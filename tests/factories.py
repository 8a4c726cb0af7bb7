"""Factory functions for synthetic episodes and versions (tests of every package use them)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

import irpo_data
from irpo_data import Episode
from irpo_data.task.card import load_task


def goal_episode(
    goal: Sequence[float],
    length: int,
    *,
    seed: int = 0,
    obs_dim: int = 6,
    action_dim: int = 4,
    reward: float = -1.0,
    success: bool = True,
) -> Episode:
    """A goal-conditioned episode (dict observation) whose desired_goal is ``goal``."""
    rng = np.random.default_rng(seed)
    goal = np.asarray(goal, np.float32)
    obs = {
        "observation": rng.normal(size=(length + 1, obs_dim)).astype(np.float32),
        "achieved_goal": rng.normal(size=(length + 1, goal.size)).astype(np.float32),
        "desired_goal": np.tile(goal, (length + 1, 1)),
    }
    terminated = np.zeros(length, bool)
    terminated[-1] = success
    return Episode(
        obs=obs,
        action=rng.uniform(-1, 1, (length, action_dim)).astype(np.float32),
        reward=np.full(length, reward, np.float32),
        terminated=terminated,
        truncated=~terminated & (np.arange(length) == length - 1),
        success=success,
    )


def flat_episode(length: int, *, seed: int = 0, obs_dim: int = 17, action_dim: int = 6) -> Episode:
    """A single-goal episode with a flat observation (HalfCheetah-like)."""
    rng = np.random.default_rng(seed)
    return Episode(
        obs=rng.normal(size=(length + 1, obs_dim)).astype(np.float32),
        action=rng.uniform(-1, 1, (length, action_dim)).astype(np.float32),
        reward=rng.normal(size=length).astype(np.float32),
        terminated=np.zeros(length, bool),
        truncated=np.arange(length) == length - 1,
    )


def reach_cell_goal(key: int) -> np.ndarray:
    """The centre of reach grid cell ``key``."""
    return load_task("reach").grid.centers([key])[0]


def reach_version(
    store: irpo_data.Store,
    cells_and_lengths: Sequence[tuple[int, int]],
    *,
    seed: int = 0,
    name: str | None = None,
    source: str = "test",
) -> irpo_data.Version:
    """A reach version with one episode per (cell, length) pair, in that order."""
    eps = [
        goal_episode(reach_cell_goal(cell), length, seed=seed + i, reward=-float(length) / length)
        for i, (cell, length) in enumerate(cells_and_lengths)
    ]
    return store.ingest(eps, task="reach", op="test", source=source, name=name)


def store_files(store: irpo_data.Store) -> dict[str, str]:
    """Every file of the store that is data (not a lock, not the derived ``cache/``), by path,
    with its sha256: what a refused or read-only command must leave as it was."""
    import hashlib

    out = {}
    for p in sorted(store.root.rglob("*")):
        rel = p.relative_to(store.root)
        if rel.parts[0] == "cache" or p.name in ("lock", "gc.lock") or not p.is_file():
            continue
        out[str(rel)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def wait_for_query(proc, timeout: float = 60.0) -> None:
    """Return once the command ``proc`` runs its query: the process that
    :func:`irpo_data.base.sandbox.run_apart` forks for it exists. (A fixed sleep lands in
    start-up on a loaded machine, where the command imports for seconds.)"""
    import time
    from pathlib import Path

    import pytest

    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    if not Path(f"/proc/{proc.pid}").exists():  # no procfs (macOS): start-up, then inside
        time.sleep(4)
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the command ended ({proc.returncode}) before its query ran")
        if children.exists() and children.read_text().split():
            return
        time.sleep(0.02)
    pytest.fail(f"no query process within {timeout} s")
