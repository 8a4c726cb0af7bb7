"""Behavioural cloning, paper Eq. 6, with the regularisers of Table 7.

    π_k^0 ← argmin_π  −E_{(s,a)~D_{k−1}}[log π(a|s)]                              (Eq. 6)

minimised per minibatch as (the loss of the ``imitation`` library's BC, which the paper used)::

    loss = −mean log π(a|s) − ent_weight · mean H[π(·|s)] + l2_weight · ½‖θ‖²

θ is every parameter of the policy. The policy is the SB3 ``ActorCriticPolicy`` that PPO then
fine-tunes (a Gaussian over actions, not squashed; gSDE when ``use_sde``), so its weights carry over
unchanged. A held-out split picks the epoch whose validation −log-likelihood is lowest; with
``patience`` the run stops once that many epochs have passed without a lower one (the policy is
the best epoch's either way, so stopping early changes no weights, only the epochs run).

A task card with a ``[bc]`` table (the paper's Table 7 values) sets the fields it names on top of
:class:`BCConfig`'s defaults; a card without one (a task the paper never tuned, such as one
derived from a dataset's env spec) starts from :data:`UNTUNED_DEFAULTS` instead.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from irpo_data.base.errors import InvalidData
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.policy.spaces import check_sorted
from irpo_train.task.bc_config import BCConfig


@dataclass
class EpochLog:
    """One point of the training curve."""

    epoch: int
    train_loss: float
    """Mean minibatch loss over the epoch (the regularised objective)."""
    train_nll: float
    """Mean −log π(a|s) over the epoch's minibatches."""
    val_nll: float | None
    """−log π(a|s) on the validation split after the epoch (None without one)."""
    entropy: float
    """Mean policy entropy over the epoch's minibatches."""


@dataclass
class BCResult:
    """What :func:`train_bc` did: the curve, the chosen epoch, the data it saw."""

    history: list[EpochLog]
    best_epoch: int
    best_val_nll: float | None
    epochs: int
    """The epochs asked for (``config.epochs``)."""
    epochs_run: int
    """Epochs trained: ``epochs``, or fewer where early stopping ended the run."""
    n_train: int
    n_val: int
    actions_clipped: int
    """Rows whose action lay outside the action space and were clipped to it."""
    seconds: float

    @property
    def stopped_early(self) -> bool:
        return self.epochs_run < self.epochs

    def kept_note(self) -> str | None:
        """One line when the kept epoch lies far below the epochs asked for (at most half of
        them): which epoch the policy is, and why; None otherwise."""
        if self.best_val_nll is None or self.best_epoch > self.epochs // 2:
            return None
        head = (f"BC kept epoch {self.best_epoch} of the {self.epochs} asked for: its "
                "validation NLL was the lowest")
        if self.stopped_early:
            return (f"{head}, and early stopping ended the run at epoch {self.epochs_run} "
                    f"after {self.epochs_run - self.best_epoch} epochs without a lower one")
        return (f"{head}; the later epochs only raised it (the policy is epoch "
                f"{self.best_epoch}'s; --patience N stops such a run early)")

    def to_dict(self) -> dict:
        return asdict(self)


class BCLoss(NamedTuple):
    loss: th.Tensor
    neglogp: th.Tensor
    entropy: th.Tensor
    l2_norm: th.Tensor


def bc_loss(
    policy: ActorCriticPolicy,
    obs: th.Tensor,
    actions: th.Tensor,
    ent_weight: float,
    l2_weight: float,
) -> BCLoss:
    """``−mean log π(a|s) − ent_weight · mean H[π(·|s)] + l2_weight · ½‖θ‖²`` on one minibatch."""
    distribution = policy.get_distribution(obs)
    neglogp = -distribution.log_prob(actions).mean()
    entropy = distribution.entropy().mean()
    l2_norm = sum(th.sum(th.square(p)) for p in policy.parameters()) / 2
    loss = neglogp - ent_weight * entropy + l2_weight * l2_norm
    return BCLoss(loss, neglogp, entropy, l2_norm)


def _check_inputs(
    obs: np.ndarray, actions: np.ndarray, observation_space: spaces.Box, action_space: spaces.Box
) -> tuple[np.ndarray, np.ndarray, int]:
    obs = np.asarray(obs, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1:] != observation_space.shape:
        raise InvalidData(f"obs must have shape (N, {observation_space.shape[0]}), got {obs.shape}")
    n = obs.shape[0]
    if actions.size != n * int(np.prod(action_space.shape)):
        raise InvalidData(f"actions {actions.shape} do not fit {n} observations of {action_space}")
    actions = actions.reshape(n, *action_space.shape)
    for name, a in (("obs", obs), ("actions", actions)):
        bad = int((~np.isfinite(a)).any(axis=tuple(range(1, a.ndim))).sum())
        if bad:
            raise InvalidData(f"{name} has {bad} rows with NaN or inf")
    clipped = np.clip(actions, action_space.low, action_space.high)
    n_clipped = int((clipped != actions).any(axis=1).sum())
    return obs, clipped, n_clipped


def _as_flat_box(space: spaces.Space, what: str) -> spaces.Box:
    if isinstance(space, spaces.Dict):
        check_sorted(space)
        space = spaces.flatten_space(space)
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise InvalidData(f"{what} space must be a 1-D Box (or a Dict of them), got {space}")
    return space


@th.no_grad()
def _nll(
    policy: ActorCriticPolicy, obs: th.Tensor, actions: th.Tensor, chunk: int = 2**16
) -> float:
    total = 0.0
    for i in range(0, len(obs), chunk):
        total += -policy.get_distribution(obs[i : i + chunk]).log_prob(actions[i : i + chunk]).sum()
    return float(total) / len(obs)


def train_bc(
    obs: np.ndarray,
    actions: np.ndarray,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    config: BCConfig | None = None,
    progress: Callable[[EpochLog], None] | None = None,
) -> tuple[ActorCriticPolicy, BCResult]:
    """Fit an ``ActorCriticPolicy`` to state-action pairs by Eq. 6; return the best epoch's policy.

    ``obs`` is ``(N, d)`` float32 in the project's flat layout (:mod:`irpo_train.policy.spaces`; a
    Dict ``observation_space`` is flattened the same way), ``actions`` is ``(N, a)`` in the action
    space (rows outside it are clipped and counted). ``progress`` is called after every epoch.
    """
    config = config or BCConfig()
    started = time.perf_counter()
    th.set_num_threads(config.num_threads)
    observation_space = _as_flat_box(observation_space, "observation")
    action_space = _as_flat_box(action_space, "action")
    obs, actions, n_clipped = _check_inputs(obs, actions, observation_space, action_space)

    # ---- split: a seeded permutation; the validation rows never reach the optimiser
    n = len(obs)
    n_val = int(round(config.val_fraction * n))
    if config.val_fraction > 0:
        n_val = max(n_val, 1)
    if n - n_val < 1:
        raise InvalidData(f"{n} state-action pairs are too few for a validation split")
    order = np.random.default_rng(config.seed).permutation(n)
    train_idx, val_idx = order[n_val:], order[:n_val]

    # ---- the policy: normalisation stats from the training split become part of it
    obs_mean = obs_std = None
    if config.normalize_obs:
        obs_mean = obs[train_idx].mean(axis=0)
        obs_std = obs[train_idx].std(axis=0)
        obs_std = np.where(obs_std < 1e-6, 1.0, obs_std)
    spec = new_spec(
        observation_space,
        action_space,
        net_arch=[int(x) for x in config.net_arch],
        use_sde=config.use_sde,
        activation=config.activation,
        obs_mean=obs_mean,
        obs_std=obs_std,
    )
    th.manual_seed(config.seed)
    policy = build_policy(spec, lr=config.lr, device=config.device)
    policy.set_training_mode(True)
    optimizer = th.optim.Adam(policy.parameters(), lr=config.lr)

    device = policy.device
    train_obs = th.as_tensor(obs[train_idx], device=device)
    train_act = th.as_tensor(actions[train_idx], device=device)
    val_obs = th.as_tensor(obs[val_idx], device=device)
    val_act = th.as_tensor(actions[val_idx], device=device)
    generator = th.Generator().manual_seed(config.seed)

    history: list[EpochLog] = []
    best_state, best_epoch, best_val = None, config.epochs, None
    for epoch in range(1, config.epochs + 1):
        # ---- one pass over the shuffled training split
        losses, nlls, entropies = [], [], []
        for batch in th.randperm(len(train_obs), generator=generator).split(config.batch_size):
            batch = batch.to(device)
            terms = bc_loss(
                policy, train_obs[batch], train_act[batch], config.ent_weight, config.l2_weight
            )
            optimizer.zero_grad()
            terms.loss.backward()
            optimizer.step()
            losses.append(terms.loss.item())
            nlls.append(terms.neglogp.item())
            entropies.append(terms.entropy.item())

        # ---- validation picks the checkpoint
        val_nll = _nll(policy, val_obs, val_act) if n_val else None
        log = EpochLog(
            epoch, float(np.mean(losses)), float(np.mean(nlls)), val_nll, float(np.mean(entropies))
        )
        history.append(log)
        if val_nll is not None and (best_val is None or val_nll < best_val):
            best_val, best_epoch = val_nll, epoch
            best_state = copy.deepcopy(policy.state_dict())
        if progress is not None:
            progress(log)
        if config.patience and epoch - best_epoch >= config.patience:
            break

    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.set_training_mode(False)
    result = BCResult(
        history=history,
        best_epoch=best_epoch,
        best_val_nll=best_val,
        epochs=config.epochs,
        epochs_run=len(history),
        n_train=len(train_idx),
        n_val=n_val,
        actions_clipped=n_clipped,
        seconds=time.perf_counter() - started,
    )
    return policy, result
