"""Checkpoint scores in worker processes.

Scoring a PPO checkpoint runs one deterministic episode per selection goal. In the training
process that is one core's work while PPO's env processes wait; a :class:`ScorePool` runs the
goals in ``workers`` processes instead, each with its own environment and a copy of the
policy's weights. Each episode is the one :func:`irpo_train.rollouts.rollout.run_goals` runs in the
training process (same reset seed, same weights, deterministic actions), so the scores do not
depend on the number of workers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from irpo_train.rollouts.rollout import PolicyActor, die_with_parent, run_goals
from irpo_train.task.task import Task

CHUNKS_PER_WORKER = 4
"""Goals are sent in this many chunks per worker, so that long episodes do not leave a worker
idle at the end."""

_POLICIES: dict[str, Any] = {}
"""Per worker process: the policy built for each spec (its weights replaced at each score)."""

_ENVS: dict[str, Any] = {}
"""Per worker process: the environment of each task."""


def _worker_init(parent: int) -> None:
    import torch

    die_with_parent(parent)
    torch.set_num_threads(1)  # one per process: the worker processes already share the cores


def score_chunk(args: tuple) -> list:
    """Run one chunk of goals: ``(task, spec JSON, weights as arrays, keys, seed)`` ->
    ``[(key, episode or None), …]`` in the order of ``keys``."""
    import torch

    from irpo_train.policy.policy_io import build_policy

    task, spec_json, weights, keys, seed = args
    if spec_json not in _POLICIES:
        _POLICIES[spec_json] = build_policy(json.loads(spec_json))
    policy = _POLICIES[spec_json]
    policy.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    if task.name not in _ENVS:
        _ENVS[task.name] = task.make_env()
    actor = PolicyActor(policy, deterministic=True)
    return list(run_goals(_ENVS[task.name], actor, task.card, keys, seed))


class ScorePool:
    """``workers`` processes that score a policy on goals; start them on first use, and
    :meth:`close` them when the run ends.

    :param task: the task whose environment and goal grid the episodes use.
    :param workers: processes (≥ 2; one scores in the training process, without a pool).
    """

    def __init__(self, task: Task, workers: int) -> None:
        self.task, self.workers = task, int(workers)
        self._pool: ProcessPoolExecutor | None = None

    def run(self, policy, keys, seed: int) -> list:
        """Each key's episode (None if it diverged) under ``policy``'s deterministic actions,
        in the order of ``keys``, as :func:`irpo_train.rollouts.rollout.run_goals` gives them."""
        from irpo_train.policy.policy_io import policy_spec

        if self._pool is None:
            # forked, as the rollouts' workers are: a fresh interpreter would import torch,
            # SB3 and the simulator again at each PPO run (seconds per worker)
            self._pool = ProcessPoolExecutor(self.workers, mp.get_context("fork"),
                                             initializer=_worker_init, initargs=(os.getpid(),))
        spec = json.dumps(policy_spec(policy), sort_keys=True)
        weights = {k: v.detach().cpu().numpy() for k, v in policy.state_dict().items()}
        keys = [int(k) for k in keys]
        chunks = [c for c in np.array_split(np.asarray(keys, dtype=np.int64),
                                            self.workers * CHUNKS_PER_WORKER) if len(c)]
        jobs = [(self.task, spec, weights, c.tolist(), seed) for c in chunks]
        return [pair for part in self._pool.map(score_chunk, jobs) for pair in part]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
