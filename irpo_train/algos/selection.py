"""Keep the best checkpoint of a PPO run, as the authors' code does (SB3 ``EvalCallback`` with a
``best_model_save_path``): π_k* is the checkpoint with the highest mean return of deterministic
rollouts on a fixed sample of goals, not simply the last one. A task card with
``[ppo] select_by = "success"`` ranks by the success rate instead, as the authors' attitude code
does (their callback keeps the best success rate).

The first candidate is the policy as PPO starts updating it (π_k^0, after the value warm-up), so
selection never hands back a policy that did worse on the sample than the one PPO began from.
Evaluation episodes use their own environment and are not counted in PPO's steps.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from torch.distributions import Normal

from irpo_data.base.errors import InvalidData
from irpo_train.algos.kl_ppo import gaussian_kl, is_value_param
from irpo_train.policy.spaces import flatten_obs
from irpo_train.rollouts.metrics import summarise
from irpo_train.rollouts.rollout import (
    PolicyActor,
    RolloutResult,
    RolloutStats,
    check_workers,
    run_goals,
)
from irpo_train.rollouts.scoring import ScorePool
from irpo_train.task.task import GoalSet, Task, check_rank, goals_spec


class BestCheckpoint(BaseCallback):
    """Every ``every`` env steps of PPO proper, score the policy on ``goals`` (by ``rank``: mean
    return of deterministic episodes, success rate on ties, or the other way round); at the
    end, load the best scored weights.

    :param task: the task whose environment and goal grid the episodes use.
    :param every: env steps between evaluations (≥ 1).
    :param goals: ``sample:N``, ``grid`` or ``keys:…`` of the task's grid, or a goal set the
        caller resolved (the card records its spec).
    :param seed: seeds the goal sample and each episode.
    :param workers: processes that run the scoring episodes (1: this process; more: a
        :class:`irpo_train.rollouts.scoring.ScorePool`, the same scores).
    :param rank: ``return`` or ``success``; None: the task card's ``[ppo] select_by``.
    """

    def __init__(self, task: Task | str, every: int, goals: str | GoalSet = "sample:128",
                 seed: int = 0, workers: int = 1, rank: str | None = None) -> None:
        super().__init__()
        if every < 1:
            raise InvalidData(f"checkpoint selection needs every >= 1 env steps, got {every}")
        self.task, self.every, self.seed = Task.of(task), int(every), int(seed)
        self.rank = (self.task.selection_rank if rank is None
                     else check_rank(rank, "checkpoint selection's rank"))
        check_workers(workers)
        self.goals, self.workers = goals_spec(goals), int(workers)
        self.keys = self.task.goal_keys(goals, seed)
        self.history: list[dict[str, Any]] = []
        self.best: tuple[float, float] | None = None
        self.best_state: dict | None = None
        self.best_timesteps: int | None = None
        self._next = 0
        self._env = None
        self._pool = None
        self._probe: np.ndarray | None = None
        self.best_runs: list | None = None
        """The kept checkpoint's ``(key, episode or None)`` of each goal, when it was scored in
        this process (not before a resume)."""
        self.start_metrics: dict[str, Any] | None = None
        """The first candidate's :func:`irpo_train.rollouts.metrics.summarise` when its actor is
        π_ref's (the warm-up trains only V and σ): an evaluation of π^0 on ``keys`` with
        ``seed``."""

    def _runs(self) -> list:
        """The policy's deterministic ``(key, episode or None)`` of each selection goal."""
        if self.workers > 1:
            self._pool = self._pool or ScorePool(self.task, self.workers)
            runs = self._pool.run(self.model.policy, self.keys, self.seed)
        else:
            if self._env is None:
                self._env = self.task.make_env()
            actor = PolicyActor(self.model.policy, deterministic=True)  # predict(): eval mode
            runs = list(run_goals(self._env, actor, self.task.card, self.keys, self.seed))
        return runs

    def _score(self) -> None:
        runs = self._runs()
        episodes = [ep for _, ep in runs]
        kept = [ep for ep in episodes if ep is not None]
        summary = summarise(kept, len(episodes))
        if not self.history and _actor_is_reference(self.model):
            self.start_metrics = summary
        score = selection_score(summary, self.rank)
        ret, success = ranked(summary)
        if self._probe is None:  # the states π^0's episodes visit, the same at every point
            self._probe = probe_states(kept)
        point = {"timesteps": int(self.model.num_timesteps), "return_mean": ret,
                 "success_rate": summary["success_rate"],
                 "failure_rate": summary["failure_rate"],
                 "length_mean": _finite(summary["length_mean"]),
                 **policy_statistics(self.model, self._probe),
                 **_last_update(self.model)}
        self.history.append(point)
        self.logger.record("select/return_mean", ret)
        if summary["success_rate"] is not None:  # a task without success logs none
            self.logger.record("select/success_rate", success)
        if self.best is None or score > self.best:
            self.best, self.best_timesteps = score, point["timesteps"]
            self.best_state = copy.deepcopy(self.model.policy.state_dict())
            self.best_runs = runs

    def _warming_up(self) -> bool:
        model = self.model
        return getattr(model, "warmup_steps_done", 0) < getattr(model, "value_warmup_steps", 0)

    def _on_rollout_start(self) -> None:
        # runs before each rollout: the policy here is what the coming PPO update starts from
        if not self._warming_up() and self.model.num_timesteps >= self._next:
            self._score()
            self._next = self.model.num_timesteps + self.every

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.history and self.history[-1]["timesteps"] != self.model.num_timesteps:
            self._score()
        if self.best_state is not None:
            self.model.policy.load_state_dict(self.best_state)
        self.close()

    def close(self) -> None:
        """Close the scoring environment or processes (a run stopped early calls it too)."""
        if self._env is not None:
            self._env.close()
            self._env = None
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """What a PPO checkpoint keeps of the selection: (JSON values, tensors)."""
        values = {"history": self.history, "best": list(self.best) if self.best else None,
                  "best_timesteps": self.best_timesteps, "next": self._next}
        tensors: dict[str, Any] = {}
        if self.best_state is not None:
            tensors["best_state"] = self.best_state
        if self._probe is not None:  # the curve's probe states, the same after a resume
            tensors["probe"] = th.from_numpy(np.ascontiguousarray(self._probe))
        return values, tensors

    def restore_state(self, values: dict[str, Any], tensors: dict[str, Any]) -> None:
        self.history = list(values["history"])
        self.best = tuple(values["best"]) if values["best"] is not None else None
        self.best_timesteps, self._next = values["best_timesteps"], values["next"]
        self.best_state = tensors.get("best_state")
        probe = tensors.get("probe")
        self._probe = None if probe is None else probe.numpy().astype(np.float32, copy=False)

    def best_rollout(self):
        """The kept checkpoint's episodes as :func:`irpo_train.rollouts.rollout.rollout` with
        ``keep="all"`` gives them for ``keys`` and ``seed`` (None: not scored in this process)."""
        if self.best_runs is None:
            return None
        kept = [(k, ep) for k, ep in self.best_runs if ep is not None]
        return RolloutResult([e for _, e in kept], [k for k, _ in kept],
                             RolloutStats.of(self.best_runs))

    def kept_start(self) -> bool:
        """Whether the kept checkpoint is the first candidate, π^0 (no update scored above it)."""
        return bool(self.history) and self.best_timesteps == self.history[0]["timesteps"]

    def card(self) -> dict[str, Any]:
        """What the policy card records: the rule, the goals it scores on (``select_goals``,
        what a rebuild reruns), the curve, the step chosen and whether that is π^0's."""
        rule = ("best mean return of deterministic episodes (success rate on ties)"
                if self.rank == "return" else
                "best success rate of deterministic episodes (mean return on ties)")
        return {"rule": rule, "rank": self.rank, "every": self.every,
                "goals": int(len(self.keys)), "select_goals": self.goals, "seed": self.seed,
                "chosen_timesteps": self.best_timesteps,
                "kept_start": self.kept_start(), "curve": self.history}


CURVE_FIELDS: tuple[str, ...] = (
    "timesteps", "return_mean", "success_rate", "failure_rate", "length_mean", "sigma_median",
    "mu_abs_mean",
    "kl_to_ref", "kl_to_ref_per_dim", "kl_coef", "entropy", "explained_variance")
"""What every point of a selection curve holds (``None`` where a value does not exist yet,
such as the explained variance before the first update)."""

PROBE_STATES = 4096
"""At most this many states (evenly spaced over the first scoring's episodes) are the probe."""


def selection_score(summary: dict[str, Any], rank: str) -> tuple[float, float]:
    """What selection compares (greater is better) for a scoring's summary: ``(return, success
    rate)`` with rank ``return``, ``(success rate, return)`` with rank ``success``; a return that
    is not finite counts as −∞ and a missing success rate as 0."""
    ret, success = ranked(summary)
    return (ret, success) if rank == "return" else (success, ret)


def ranked(summary: dict[str, Any]) -> tuple[float, float]:
    """A scoring's ``(mean return, success rate)`` as selection ranks them: a return that is
    not finite as −∞, a missing success rate as 0."""
    ret = summary["return_mean"] if math.isfinite(summary["return_mean"]) else -math.inf
    return ret, summary["success_rate"] or 0.0


def probe_states(episodes) -> np.ndarray:
    """The flat observations the episodes visited (their final ones excluded), at most
    :data:`PROBE_STATES` of them, evenly spaced: the states σ, |μ| and the KL are measured on."""
    rows = [flatten_obs(ep.obs) if isinstance(ep.obs, dict) else np.asarray(ep.obs)
            for ep in episodes]
    states = np.concatenate([r[:-1] for r in rows if len(r) > 1]) if rows else np.zeros((0, 0))
    if len(states) > PROBE_STATES:
        states = states[np.linspace(0, len(states) - 1, PROBE_STATES).astype(int)]
    return states.astype(np.float32, copy=False)


def policy_statistics(model, states: np.ndarray) -> dict[str, Any]:
    """π's action distribution on ``states``::

        sigma_median      median over states and action dimensions of σ_π(s)
        mu_abs_mean       mean over states and dimensions of |μ_π(s)| (before clipping)
        kl_to_ref         KL(π_ref(·|s) ‖ π(·|s)) per dimension, averaged over states and dims
        kl_to_ref_per_dim the same, one value per action dimension
        kl_coef           λ in effect now
        entropy           mean entropy of π(·|s) (nats, summed over dimensions)
    """
    if not len(states):
        return {k: None for k in ("sigma_median", "mu_abs_mean", "kl_to_ref",
                                  "kl_to_ref_per_dim", "kl_coef", "entropy")}
    policy = model.policy
    with th.no_grad():
        obs = th.as_tensor(states, device=policy.device)
        pi = policy.get_distribution(obs)
        dist = pi.distribution
        ref = model.ref_policy.get_distribution(obs).distribution
        per_dim = th.stack([gaussian_kl(_dim(ref, i), _dim(dist, i), "sum")
                            for i in range(dist.loc.shape[-1])], dim=-1).mean(dim=0)
        entropy = dist.entropy().sum(dim=-1).mean()
    return {"sigma_median": float(dist.scale.median()), "mu_abs_mean": float(dist.loc.abs().mean()),
            "kl_to_ref": float(per_dim.mean()), "kl_to_ref_per_dim": per_dim.tolist(),
            "kl_coef": float(model.current_kl_coef()), "entropy": float(entropy)}


def _actor_is_reference(model) -> bool:
    """Whether π's deterministic actions are π_ref's: every weight but V(s)'s and log σ equal."""
    ref = model.ref_policy.state_dict()
    return all(th.equal(v, ref[k]) for k, v in model.policy.state_dict().items()
               if not is_value_param(k) and k != "log_std")


def _dim(dist, i: int):
    return Normal(dist.loc[..., i:i + 1], dist.scale[..., i:i + 1])


def _last_update(model) -> dict[str, Any]:
    """The explained variance of V(s) on the last rollout (None before the first update)."""
    curve = getattr(model, "kl_history", None) or []
    return {"explained_variance": curve[-1].get("explained_variance") if curve else None}


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
