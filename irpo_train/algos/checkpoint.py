"""Checkpoints of a KL-PPO run, so that an interrupted run continues where it stopped.

A checkpoint is taken after an update, every ``every`` env steps. At each one, every env ends its
episode and starts a new one from a seed derived from the run's seed and the checkpoint's index
(:func:`episode_seed`): the simulator's mid-episode state is then not needed, and a run resumed
from the checkpoint steps through the same episodes as the uninterrupted run, which took the same
checkpoints. What is saved, in a folder, without pickle::

    <folder>/
      state.json     counters (env steps, updates, warm-up steps), the curve, recent episode
                     returns, the reward normaliser's statistics, the callbacks' JSON state,
                     Python's RNG state and the sha256 of tensors.pt
      tensors.pt     π, π_ref, Adam's state, torch's and numpy's RNG states, the callbacks'
                     tensors (read back with ``weights_only=True``)

The folder is replaced atomically (written beside it, then renamed), so a kill while saving
leaves the previous checkpoint whole.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import random
import shutil
from collections import deque
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch as th

from irpo_data.base import fsutil
from irpo_data.base.errors import IntegrityError, InvalidData
from irpo_train.envs.vec_env import normalizer_state, restore_normalizer

STATE_FILE = "state.json"
TENSORS_FILE = "tensors.pt"
FORMAT = "irpo-ppo-checkpoint/1"


class Resumable(Protocol):
    """A callback whose state a checkpoint carries (``selection.BestCheckpoint``)."""

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(JSON values, tensors)."""
        ...

    def restore_state(self, values: dict[str, Any], tensors: dict[str, Any]) -> None: ...


def episode_seed(run_seed: int | None, index: int) -> int:
    """The seed of the envs' episodes after checkpoint ``index`` (env i: this + i)."""
    entropy = [0 if run_seed is None else int(run_seed), int(index)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0] % (2**31 - 1024))


class Checkpointer:
    """``model.after_update``: every ``every`` env steps, restart the episodes and save.

    :param folder: where the checkpoint lives (replaced at each save).
    :param every: env steps between checkpoints (≥ 1).
    :param extras: callbacks whose state travels with the checkpoint, by name.
    """

    def __init__(self, folder: str | Path, every: int,
                 extras: dict[str, Resumable] | None = None) -> None:
        if every < 1:
            raise InvalidData(f"checkpoints need every >= 1 env steps, got {every}")
        self.folder, self.every = Path(folder), int(every)
        self.extras = dict(extras or {})
        self.index = 0

    def __call__(self, model) -> None:
        if model.num_timesteps < (self.index + 1) * self.every:
            return
        if model.num_timesteps >= model._run_end:  # the run ends here: nothing to resume
            return
        self.index = model.num_timesteps // self.every
        model.restart_episodes(episode_seed(model.seed, self.index))
        save(model, self.folder, self.index, self.extras)

    def resume(self, model, learn_timesteps: int | None = None) -> bool:
        """Restore ``model`` and the extras from the folder; False when there is none. The
        checkpoint's counters must be those of a checkpoint this run takes: a multiple of the
        rollout, at its index's step, and within ``learn_timesteps``; else one line."""
        if not (self.folder / STATE_FILE).is_file():
            return False
        self.index = restore(model, self.folder, self.extras)
        steps, rollout = model.num_timesteps, model.n_steps * model.n_envs
        beyond = learn_timesteps is not None and steps >= learn_timesteps
        if (steps % rollout or self.index != steps // self.every or steps <= 0 or beyond
                or not 0 <= model.warmup_steps_done <= steps):
            total = "" if learn_timesteps is None else f", {learn_timesteps:,} in all"
            raise IntegrityError(f"checkpoint {self.folder} claims {steps:,} env steps at index "
                                 f"{self.index}, which this run (checkpoints every "
                                 f"{self.every:,} steps{total}) never takes; refused")
        model.env.seed(episode_seed(model.seed, self.index))
        model._last_obs = None  # learn() resets the envs with that seed
        return True

    def discard(self) -> None:
        """Remove the checkpoint (after the run's result is committed)."""
        shutil.rmtree(self.folder, ignore_errors=True)


def _numpy_rng() -> tuple[dict[str, Any], th.Tensor]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return ({"name": name, "pos": int(pos), "has_gauss": int(has_gauss),
             "cached_gaussian": float(cached)}, th.from_numpy(np.asarray(keys, dtype=np.int64)))


def _set_numpy_rng(values: dict[str, Any], keys: th.Tensor) -> None:
    np.random.set_state((values["name"], keys.numpy().astype(np.uint32), values["pos"],
                         values["has_gauss"], values["cached_gaussian"]))


def save(model, folder: Path, index: int, extras: dict[str, Resumable]) -> None:
    """Write the checkpoint of ``model`` (see the module docstring)."""
    np_values, np_keys = _numpy_rng()
    tensors: dict[str, Any] = {
        "policy": model.policy.state_dict(), "ref_policy": model.ref_policy.state_dict(),
        "optimizer": model.policy.optimizer.state_dict(), "torch_rng": th.get_rng_state(),
        "numpy_rng_keys": np_keys, "extras": {},
    }
    values: dict[str, Any] = {
        "format": FORMAT, "index": index, "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates), "episode_num": int(model._episode_num),
        "warmup_steps_done": int(model.warmup_steps_done), "kl_history": model.kl_history,
        "ep_info_buffer": [{k: float(v) for k, v in info.items()}
                           for info in (model.ep_info_buffer or [])],
        "ep_success_buffer": [bool(x) for x in (model.ep_success_buffer or [])],
        "normalizer": normalizer_state(model.env), "numpy_rng": np_values,
        "python_rng": _python_rng(), "extras": {},
    }
    for name, extra in extras.items():
        values["extras"][name], tensors["extras"][name] = extra.checkpoint_state()
    staged = fsutil.tmp_path(folder.parent)
    staged.mkdir(parents=True)
    th.save(tensors, staged / TENSORS_FILE)
    values["tensors_sha256"] = fsutil.sha256_file(staged / TENSORS_FILE)
    (staged / STATE_FILE).write_text(json.dumps(values, allow_nan=True))
    fsutil.fsync_file(staged / TENSORS_FILE)
    fsutil.fsync_file(staged / STATE_FILE)
    old = None
    if folder.exists():
        old = fsutil.tmp_path(folder.parent)
        folder.rename(old)
    staged.rename(folder)
    fsutil.fsync_dir(folder.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _python_rng() -> list:
    version, state, gauss = random.getstate()
    return [version, list(state), gauss]


def restore(model, folder: Path, extras: dict[str, Resumable]) -> int:
    """Load the checkpoint into ``model`` (built as for a fresh run); returns its index. Any
    part that is missing, of the wrong type or shape is one line (:class:`IntegrityError`)."""
    try:
        values = fsutil.parse_json((folder / STATE_FILE).read_text())
    except (OSError, ValueError) as e:
        raise IntegrityError(f"checkpoint {folder} is unreadable: {e}") from None
    if not isinstance(values, dict) or values.get("format") != FORMAT:
        raise IntegrityError(f"checkpoint {folder} is not a {FORMAT} checkpoint")
    digest = fsutil.sha256_file(folder / TENSORS_FILE) if (folder / TENSORS_FILE).is_file() \
        else None
    if digest != values.get("tensors_sha256"):
        raise IntegrityError(f"checkpoint {folder}: {TENSORS_FILE} is missing or damaged")
    try:
        tensors = th.load(folder / TENSORS_FILE, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError):
        raise IntegrityError(f"checkpoint {folder}: {TENSORS_FILE} holds more than tensors or "
                             "does not load; refused") from None
    try:
        return _restore(model, values, tensors, extras)
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError,
            OverflowError) as e:  # OverflowError: an RNG state out of its range
        why = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise IntegrityError(f"checkpoint {folder} does not fit this run ({why}); refused "
                             "(remove it to start the run afresh)") from None


def _restore(model, values: dict[str, Any], tensors: dict[str, Any],
             extras: dict[str, Resumable]) -> int:
    counters = ("num_timesteps", "n_updates", "episode_num", "warmup_steps_done", "index")
    if not all(isinstance(values.get(k), int) and not isinstance(values.get(k), bool)
               and values[k] >= 0 for k in counters):
        raise ValueError("a counter is missing or not a count")
    model.policy.load_state_dict(tensors["policy"])
    model.ref_policy.load_state_dict(tensors["ref_policy"])
    model.policy.optimizer.load_state_dict(tensors["optimizer"])
    model.num_timesteps = values["num_timesteps"]
    model._n_updates = values["n_updates"]
    model._episode_num = values["episode_num"]
    model.warmup_steps_done = values["warmup_steps_done"]
    model.kl_history = list(values["kl_history"])
    window = model._stats_window_size
    model.ep_info_buffer = deque(values["ep_info_buffer"], maxlen=window)
    model.ep_success_buffer = deque(values["ep_success_buffer"], maxlen=window)
    restore_normalizer(model.env, values["normalizer"])
    for name, extra in extras.items():
        if name not in values["extras"]:
            raise ValueError(f"no state for {name!r}")
        extra.restore_state(values["extras"][name], tensors["extras"][name])
    th.set_rng_state(tensors["torch_rng"])
    _set_numpy_rng(values["numpy_rng"], tensors["numpy_rng_keys"])
    version, state, gauss = values["python_rng"]
    random.setstate((version, tuple(state), gauss))
    return int(values["index"])


def config_key(payload: dict[str, Any]) -> str:
    """A short stable key of a run's inputs (the folder name of its checkpoint)."""
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
