"""Trainers on pinned versions, writing policies with a card that closes the lineage.

``train_bc_on``: version -> π_k^0 (Eq. 6). ``train_ppo_from``: π_k^0 -> π_k* (Eq. 7, KL to π_k^0).
``evaluate_policy``: deterministic rollouts of a stored policy over goals of the grid.
Each reads data only through ``Version.to_numpy`` and writes only through the policy registry.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from typing import Any

import numpy as np

from irpo_data.errors import SchemaMismatch
from irpo_data.goals import load_task
from irpo_data.policies import PolicyRecord


def _spaces(task: str):
    import gymnasium as gym

    from irpo_train.tasks import make_env

    env = make_env(task)
    try:
        return env.observation_space, env.action_space, gym.spaces.flatdim(env.observation_space)
    finally:
        env.close()


def bc_config(task: str, **overrides: Any):
    """The task card's Table 7 values, with ``overrides`` (None values ignored)."""
    from irpo_train.bc import BCConfig

    raw = load_task(task).raw
    values = {k: v for k, v in raw.get("bc", {}).items()
              if k in {f.name for f in dataclasses.fields(BCConfig)}}
    values["net_arch"] = list(raw.get("policy_net", [256, 256]))
    values["use_sde"] = bool(raw.get("ppo", {}).get("use_sde", True))
    values.update({k: v for k, v in overrides.items() if v is not None})
    return BCConfig(**values)


def ppo_config(task: str, **overrides: Any):
    """The task card's Table 8 values, with ``overrides`` (None values ignored)."""
    from irpo_train.kl_ppo import KLPPOConfig

    raw = dict(load_task(task).raw.get("ppo", {}))
    if "train_steps" in raw:
        raw["total_timesteps"] = raw.pop("train_steps")
    names = {f.name for f in dataclasses.fields(KLPPOConfig)}
    values = {k: v for k, v in raw.items() if k in names}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return KLPPOConfig(**values)


def _next_bc_name(store) -> str:
    taken = store.policies.refs()
    n = 1
    while f"pi{n}_0" in taken:
        n += 1
    return f"pi{n}_0"


def _ppo_name(store, init: PolicyRecord) -> str:
    m = re.fullmatch(r"pi(\d+)_0", init.name or "")
    base = f"pi{m.group(1)}_star" if m else f"{init.name or 'pi'}_ppo"
    return store.policies.next_name(base)


def train_bc_on(
    store,
    dataset: str,
    task: str | None = None,
    *,
    name: str | None = None,
    progress: Callable | None = None,
    **overrides: Any,
) -> PolicyRecord:
    """BC (Eq. 6) on a pinned version; the card names the version by id."""
    from irpo_train.bc import train_bc
    from irpo_train.policy_io import save_policy
    from irpo_train.spaces import flatten_obs

    version = store.get(dataset)
    task = task or version.task
    if version.task != task:
        raise SchemaMismatch(f"version {dataset} is of task {version.task!r}, not {task!r}")
    obs_space, act_space, _ = _spaces(task)
    config = bc_config(task, **overrides)
    arrays = version.to_numpy(["obs", "action"])
    obs_keys = [k for k in arrays if k.startswith("obs")]
    if obs_keys == ["obs"]:
        obs = arrays["obs"].astype(np.float32, copy=False)
    else:
        obs = flatten_obs({k[4:]: arrays[k] for k in obs_keys})
    policy, result = train_bc(obs, arrays["action"], obs_space, act_space, config, progress)
    card = {
        "algo": "bc", "task": task, "dataset": version.id, "init": None, "reference": None,
        "hyperparameters": dataclasses.asdict(config), "seed": config.seed,
        "metrics": {"best_epoch": result.best_epoch, "best_val_nll": result.best_val_nll,
                    "n_train": result.n_train, "n_val": result.n_val},
        "curve": [dataclasses.asdict(e) for e in result.history],
    }
    with store.writing():
        staged = store.policies.staging()
        save_policy(policy, staged, meta={"task": task, "dataset": version.id})
        return store.policies.commit(staged, card, name or _next_bc_name(store))


def train_ppo_from(
    store,
    init: str,
    task: str | None = None,
    *,
    name: str | None = None,
    callback=None,
    select_every: int = 0,
    select_goals: str = "sample:128",
    **overrides: Any,
) -> PolicyRecord:
    """KL-regularised PPO (Eq. 7) from a stored policy, KL to that policy frozen.

    ``select_every`` > 0 keeps the best checkpoint, scored every that many env steps on
    ``select_goals`` (:class:`irpo_train.selection.BestCheckpoint`); 0 keeps the last."""
    import gymnasium as gym

    from irpo_train.kl_ppo import train_kl_ppo
    from irpo_train.policy_io import load_policy, save_policy
    from irpo_train.tasks import make_env

    record = store.policies.get(init)
    task = task or record.task
    if record.task != task:
        raise SchemaMismatch(f"policy {init} was trained for task {record.task!r}, not {task!r}")
    config = ppo_config(task, **overrides)  # refuses λ < 0 before any work
    init_policy = load_policy(record.folder, device=config.device)
    selector = None
    if select_every:
        from irpo_train.selection import BestCheckpoint

        selector = BestCheckpoint(task, select_every, select_goals, seed=config.seed or 0)
    env = make_env(task)
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    callbacks = [cb for cb in (callback, selector) if cb is not None]
    model = train_kl_ppo(env, init_policy, config, callback=callbacks or None)
    env.close()
    curve = list(getattr(model, "kl_history", []))
    card = {
        "algo": "kl_ppo", "task": task, "dataset": record.card.get("dataset"),
        "init": record.id, "reference": record.id,
        "hyperparameters": dataclasses.asdict(config), "seed": config.seed,
        "metrics": {"timesteps": int(model.num_timesteps),
                    "log_std_shift": model.log_std_shift}, "curve": curve,
        "selection": selector.card() if selector else None,
    }
    with store.writing():
        staged = store.policies.staging()
        save_policy(model.policy, staged, meta={"task": task, "init": record.id})
        return store.policies.commit(staged, card, name or _ppo_name(store, record))


def evaluate_policy(
    store, policy: str, task: str | None = None, goals: str = "grid", *, seed: int = 0,
    workers: int = 1, progress: Callable | None = None,
) -> dict[str, Any]:
    """Success rate, return and length (mean ± std) of deterministic rollouts over goals."""
    from irpo_train.evaluate import summarise
    from irpo_train.rollout import ActorSpec, choose_goals, rollout

    record = store.policies.get(policy)
    task = task or record.task
    if record.task != task:
        raise SchemaMismatch(f"policy {policy} was trained for task {record.task!r}, not {task!r}")
    keys = choose_goals(load_task(task), goals, seed)
    spec = ActorSpec("policy", str(record.folder), f"policy:{record.id}")
    result = rollout(task, spec, keys, seed=seed, keep="all", workers=workers, progress=progress)
    return summarise(result.episodes, result.stats.tried) | {"policy": record.id, "task": task}
