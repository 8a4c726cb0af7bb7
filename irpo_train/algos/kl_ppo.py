"""PPO regularised towards the BC policy, paper Eq. 7.

    π_k* ← argmax_π E[ Σ_t γ^t ( r(s_t, a_t) − λ_k log(π(a_t|s_t) / π_k^0(a_t|s_t)) ) ]    (Eq. 7)

implemented as the authors did (SB3 PPO, App. D): PPO's loss plus ONE term, the analytic
``λ · KL(π_ref(·|s) ‖ π(·|s))`` averaged over the minibatch's states, where π_ref is a frozen copy
of the BC policy π_k^0 and π starts from its weights::

    loss = policy_loss + ent_coef · entropy_loss + vf_coef · value_loss + λ · kl_to_ref

Before PPO proper, a value warm-up (App. D): the policy is frozen and only V(s) is fitted on
on-policy rollouts, so the first policy gradients use a value function that knows the BC policy.

λ schedules (the paper's three baselines, §5.1; IRPO itself passes a fixed λ_k per iteration):

- ``fixed``:    λ_t = λ
- ``annealed``: λ_t = λ · (fraction of ``learn()``'s steps left), linearly to 0
- ``ema``:      λ_t = λ, and after every PPO iteration π_ref ← α · π_ref + (1 − α) · π (parameters)
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import LinearSchedule, explained_variance, polyak_update
from stable_baselines3.common.vec_env import VecEnv
from torch.distributions import Normal
from torch.nn import functional as F

from irpo_data.base.errors import InvalidData
from irpo_train.policy.forward import values_and_distribution
from irpo_train.policy.grouped_rollout import collect_grouped
from irpo_train.policy.policy_io import policy_kwargs, policy_spec
from irpo_train.policy.spaces import check_sorted
from irpo_train.task.ppo_config import (
    VALUE_INITS,
    KLPPOConfig,
    KLReduction,
    KLSchedule,
    ValueInit,
    WarmupMode,
    _check_kl_args,
    check_fused_adam,
    check_log_std_floor,
    check_update_threads,
    learn_timesteps,
    warmup_timesteps,
)

ADAM_KWARGS: dict[str, Any] = {"eps": 1e-5, "fused": True}
"""The policy's Adam under ``fused_adam``: SB3's PPO settings (``eps`` 1e-5) with torch's fused
kernel, one pass over all parameters per step instead of a dozen small ops for each (Reach's
256×256 nets: 0.35 against 1.1 ms per minibatch). Its results differ from the loop's in the last
bits."""


def gaussian_kl(p: Normal, q: Normal, reduction: KLReduction = "sum") -> th.Tensor:
    """KL(p ‖ q) of two diagonal Gaussians over the d action dimensions, one value per state::

    kl_i = log(σ_q,i / σ_p,i) + (σ_p,i² + (μ_p,i − μ_q,i)²) / (2 σ_q,i²) − ½
    sum:  Σ_i kl_i             (the KL of the joint distribution)
    mean: (1/d) Σ_i kl_i       (the authors' code: SB3's per-dimension KL, averaged)
    """
    var_p, var_q = p.scale.square(), q.scale.square()
    per_dim = th.log(q.scale / p.scale) + (var_p + (p.loc - q.loc).square()) / (2 * var_q) - 0.5
    return per_dim.mean(dim=-1) if reduction == "mean" else per_dim.sum(dim=-1)


def kl_to_reference(ref_policy: ActorCriticPolicy, obs: th.Tensor, pi: Distribution,
                    reduction: KLReduction = "sum") -> th.Tensor:
    """KL(π_ref(·|s) ‖ π(·|s)) per state, summed or averaged over action dimensions
    (:func:`gaussian_kl`); gradients flow into π only.

    Both SB3 Gaussians (``DiagGaussianDistribution`` and gSDE's ``StateDependentNoiseDistribution``)
    keep the per-state Normal in ``.distribution``; with gSDE its variance is
    ``latent_sde(s)² · exp(log_std)²``, still a diagonal Gaussian per state.
    """
    with th.no_grad():
        ref = ref_policy.get_distribution(obs).distribution
    return gaussian_kl(ref, pi.distribution, reduction)


def raise_log_std(policy: ActorCriticPolicy, floor: float) -> float:
    """Raise π's exploration noise to a floor; return the shift (0 when already at or above it)::

        shift = max(0, floor − median(log σ)),   log σ ← log σ + shift   (every parameter)

    log σ is the policy's ``log_std`` parameter (gSDE: one per latent feature and action; σ(s) is
    then scaled by the same ``e^shift`` in every state). BC on rollouts of a deterministic policy
    fits σ to its own residual; on reach's D_1 that left log σ at about −3.9 against −2.8 on the
    demonstrator's D_0, and PPO's clipped ratio then barely moves the policy.
    """
    check_log_std_floor(floor)
    with th.no_grad():
        shift = max(0.0, float(floor) - float(policy.log_std.median()))
        policy.log_std.add_(shift)
    return shift


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """``torch.set_num_threads(threads)`` inside the block, the count before it after (None:
    no change)."""
    before = th.get_num_threads()
    if threads is None or threads == before:
        yield
        return
    th.set_num_threads(threads)
    try:
        yield
    finally:
        th.set_num_threads(before)


VALUE_PREFIXES: tuple[str, ...] = ("mlp_extractor.value_net.", "value_net.")
"""The parameters of V(s) in an SB3 ``ActorCriticPolicy`` (separate actor and critic networks)."""


def is_value_param(name: str) -> bool:
    """Whether the state-dict entry ``name`` belongs to the value function V(s) only."""
    return name.startswith(VALUE_PREFIXES)


def with_fused_adam(kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """A policy's keyword arguments with :data:`ADAM_KWARGS` as its optimizer's, unless they
    name an optimizer or its arguments themselves."""
    kwargs = dict(kwargs or {})
    if kwargs.get("optimizer_class", th.optim.Adam) is th.optim.Adam:
        kwargs.setdefault("optimizer_kwargs", dict(ADAM_KWARGS))
    return kwargs


def _frozen_copy(policy: ActorCriticPolicy) -> ActorCriticPolicy:
    """A new policy with the same constructor arguments and weights, eval mode, no gradients.

    (Rebuilt the way SB3 reloads policies; ``deepcopy`` fails on gSDE's sampled noise matrix.)
    Building it draws initial weights from torch's generator; that draw happens on a fork of the
    generator, so a KLPPO run consumes the same random numbers as SB3's PPO.
    """
    with th.random.fork_rng(devices=[]):
        ref = type(policy)(**policy._get_constructor_parameters()).to(policy.device)
    ref.load_state_dict(policy.state_dict())
    ref.optimizer = None  # type: ignore[assignment]  # never stepped
    ref.set_training_mode(False)
    return ref.requires_grad_(False)


class KLPPO(PPO):
    """SB3 PPO with ``λ · KL(π_ref ‖ π)`` added to its loss and a value warm-up first.

    :param init_policy: the BC policy π_k^0. PPO starts from its weights (its architecture and
        ``use_sde`` become this model's) and π_ref is a frozen copy of it. Without it, π_ref is a
        frozen copy of the freshly initialised policy.
    :param kl_coef: λ ≥ 0.
    :param kl_schedule: ``fixed``, ``annealed`` or ``ema`` (see the module docstring).
    :param kl_reduction: ``mean`` (the authors': KL per action dimension, averaged) or ``sum``
        (the KL of the joint Gaussian, d times the mean).
    :param ema_alpha: α of the ``ema`` schedule, applied once per PPO iteration.
    :param value_warmup_steps: environment steps (rounded up to whole rollouts) of value warm-up.
    :param warmup_mode: ``separate`` (the authors'): the warm-up is its own phase before the PPO
        budget, with its own lr schedule over its own length; the actor's layers are frozen and
        V(s) and log σ train under the full loss. ``inside``: the warm-up is the first part of
        the budget and trains V(s) alone (log σ frozen too).
    :param log_std_floor: None, or the least median of π's log σ parameters at the start: below
        it, every one is raised by the difference (:func:`raise_log_std`). π_ref keeps the BC σ.
    :param value_init: ``fresh`` (default): V(s) starts from SB3's initialisation. ``copy``:
        V(s) is the BC policy's value head. BC never trains that head, and its L2 term (Table 7,
        on every parameter) drives it to ~1e-35: a copied V(s) is then a constant that cannot
        learn the state (every gradient of its weights is a product of near-zero weights), so
        the value warm-up fits one number and the explained variance stays 0.
    :param rollout_in_groups: collect each rollout where the envs step, one message per
        process and rollout (:mod:`irpo_train.policy.grouped_rollout`); False, or an env stack or
        policy that path does not cover: SB3's rollout, one round trip per env step.
    :param update_threads: torch's threads during each update, while the env processes wait
        for the next rollout (None: as many as the rest of the run uses).
    :param fused_adam: step the policy with torch's fused Adam (:data:`ADAM_KWARGS`, given to
        ``policy_kwargs`` unless they name an optimizer or its arguments themselves); False:
        SB3's Adam, torch's loop over the parameters.
    :param ppo_kwargs: passed to :class:`stable_baselines3.PPO`.
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: gym.Env | VecEnv | str,
        *,
        init_policy: ActorCriticPolicy | None = None,
        kl_coef: float = 0.1,
        kl_schedule: KLSchedule = "fixed",
        kl_reduction: KLReduction = "mean",
        ema_alpha: float = 0.99,
        value_warmup_steps: int = 0,
        warmup_mode: WarmupMode = "inside",
        log_std_floor: float | None = None,
        value_init: ValueInit = "fresh",
        rollout_in_groups: bool = True,
        update_threads: int | None = None,
        fused_adam: bool = True,
        **ppo_kwargs: Any,
    ) -> None:
        if value_init not in VALUE_INITS:
            raise InvalidData(f"unknown value_init {value_init!r}; one of {', '.join(VALUE_INITS)}")
        self.value_init = value_init
        self.rollout_in_groups = bool(rollout_in_groups)
        check_update_threads(update_threads)
        self.update_threads = update_threads
        _check_kl_args(kl_coef, kl_schedule, ema_alpha, value_warmup_steps, kl_reduction,
                       warmup_mode)
        check_log_std_floor(log_std_floor)
        if init_policy is not None:
            if ppo_kwargs.get("policy_kwargs"):
                raise InvalidData("pass either init_policy or policy_kwargs, not both")
            if ppo_kwargs.setdefault("use_sde", init_policy.use_sde) != init_policy.use_sde:
                raise InvalidData(
                    f"the BC policy has use_sde={init_policy.use_sde} but PPO is asked for "
                    f"use_sde={ppo_kwargs['use_sde']}; train BC with the same use_sde"
                )
            ppo_kwargs["policy_kwargs"] = policy_kwargs(policy_spec(init_policy))
        check_fused_adam(fused_adam)
        if fused_adam:
            ppo_kwargs["policy_kwargs"] = with_fused_adam(ppo_kwargs.get("policy_kwargs"))
        self.kl_coef = float(kl_coef)
        self.kl_schedule = kl_schedule
        self.kl_reduction = kl_reduction
        self.ema_alpha = float(ema_alpha)
        self.value_warmup_steps = int(value_warmup_steps)
        self.warmup_mode = warmup_mode
        self.warmup_steps_done = 0
        self.kl_history: list[dict[str, Any]] = []
        self.after_update: Callable[[KLPPO], None] | None = None
        """Called after every update (the checkpointer of :mod:`irpo_train.algos.checkpoint`)."""
        self._run_end = 0
        super().__init__(policy, env, **ppo_kwargs)
        if init_policy is not None:
            self._start_from(init_policy)
        self.log_std_shift = 0.0
        if log_std_floor is not None:
            self.log_std_shift = raise_log_std(self.policy, log_std_floor)

    # -- the run's phases: value warm-up, then PPO ---------------------------------------------

    @property
    def rollout_steps(self) -> int:
        """Environment steps of one rollout (``n_steps`` × number of envs)."""
        return self.n_steps * self.n_envs

    def warmup_timesteps(self) -> int:
        """Env steps the warm-up takes: ``value_warmup_steps`` rounded up to whole rollouts."""
        return warmup_timesteps(self.value_warmup_steps, self.rollout_steps)

    def learn_timesteps(self, ppo_timesteps: int) -> int:
        """What to pass to ``learn()`` for a PPO budget (:func:`learn_timesteps`)."""
        return learn_timesteps(ppo_timesteps, self.value_warmup_steps, self.rollout_steps,
                               self.warmup_mode)

    def warming_up(self) -> bool:
        """Whether the next update is one of the value warm-up's."""
        return self.warmup_steps_done < self.value_warmup_steps

    def _setup_learn(self, total_timesteps: int, *args: Any, **kwargs: Any):
        total, callback = super()._setup_learn(total_timesteps, *args, **kwargs)
        self._run_end = int(total)
        return total, callback

    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int
                                           ) -> None:
        """Progress of the current phase, 1 → 0: the lr, clip range and ``annealed`` λ schedules
        run over the warm-up and then again over PPO when the warm-up is ``separate``.

        SB3 calls this after a rollout, before the update that uses it; progress is taken at
        the rollout's start, so update j of n runs at ``1 − (j − 1)/n`` of the schedule: the
        first at the full lr, the last at lr/n. (Taken at the rollout's end, as SB3 does, the
        last update of every phase runs at lr 0, and a one-update budget trains nothing.)"""
        start, end = 0, max(self._run_end, total_timesteps)
        if self.warmup_mode == "separate" and self.value_warmup_steps:
            if self.warming_up():
                end = self.warmup_timesteps()
            else:
                start = self.warmup_timesteps()
        began = max(start, num_timesteps - self.rollout_steps)
        self._current_progress_remaining = 1.0 - (began - start) / max(end - start, 1)

    def collect_rollouts(self, env: VecEnv, callback, rollout_buffer, n_rollout_steps: int
                         ) -> bool:
        """SB3's rollout, collected in groups where the envs step when ``rollout_in_groups``
        (:func:`irpo_train.policy.grouped_rollout.collect_grouped`)."""
        if self.rollout_in_groups:
            done = collect_grouped(self, env, callback, rollout_buffer, n_rollout_steps)
            if done is not None:
                return done
        return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)

    def restart_episodes(self, seed: int) -> None:
        """End every env's episode and start new ones from ``seed`` (env i: seed + i)."""
        self.env.seed(seed)
        self._last_obs = self.env.reset()  # type: ignore[assignment]
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.action_space, spaces.Box):
            raise InvalidData(f"KL-PPO needs a Box action space, got {self.action_space}")
        self.ref_policy = _frozen_copy(self.policy)

    def _start_from(self, init_policy: ActorCriticPolicy) -> None:
        """π ← π_k^0 (weights), π_ref ← frozen copy of π_k^0."""
        obs_shape, act_space = init_policy.observation_space.shape, init_policy.action_space
        if obs_shape != self.observation_space.shape:
            raise InvalidData(
                f"the BC policy sees observations of shape {obs_shape}, "
                f"the environment gives {self.observation_space.shape}"
            )
        same_bounds = np.array_equal(act_space.low, self.action_space.low) and np.array_equal(
            act_space.high, self.action_space.high
        )
        if act_space.shape != self.action_space.shape or not same_bounds:
            raise InvalidData(f"the BC policy acts in {act_space}, the env in {self.action_space}")
        fresh = {k: v.clone() for k, v in self.policy.state_dict().items() if is_value_param(k)}
        self.policy.load_state_dict(init_policy.state_dict())
        if self.value_init == "fresh":  # V(s) as SB3 initialises it, not BC's untrained head
            self.policy.load_state_dict(fresh, strict=False)
        self.ref_policy = _frozen_copy(self.policy)

    def take_value_from(self, policy: ActorCriticPolicy) -> None:
        """V(s) ← ``policy``'s value function: PPO continues the critic an earlier run learned
        (the previous iteration's π*) instead of starting one afresh; the actor and π_ref stay
        π_k^0's. Refused in one line when that policy's value layers are shaped otherwise."""
        mine = {k: v for k, v in self.policy.state_dict().items() if is_value_param(k)}
        theirs = {k: v for k, v in policy.state_dict().items() if is_value_param(k)}
        if {k: tuple(v.shape) for k, v in mine.items()} != {
                k: tuple(v.shape) for k, v in theirs.items()}:
            raise InvalidData("the policy to take V(s) from has value layers of another shape "
                              "than this PPO's (another net_arch)")
        self.policy.load_state_dict(theirs, strict=False)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "after_update"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "ref_policy"], variables

    def current_kl_coef(self) -> float:
        """λ_t under the schedule (``annealed``: λ times SB3's progress remaining, 1 → 0)."""
        if self.kl_schedule == "annealed":
            return self.kl_coef * max(0.0, float(self._current_progress_remaining))
        return self.kl_coef

    def train(self) -> None:
        """One update on the rollout buffer: a warm-up update while the warm-up lasts, else PPO's
        clipped loss plus ``λ · kl_to_ref``; then ``after_update``."""
        with torch_threads(self.update_threads):
            if not self.warming_up():
                self._train_ppo("ppo")
            elif self.warmup_mode == "inside":
                self._train_value_only()
            else:
                self._train_frozen_actor()
        if self.after_update is not None:
            self.after_update(self)

    def _actor_parameters(self) -> list[th.nn.Parameter]:
        """The layers that give π's mean: frozen in a ``separate`` warm-up (log σ is not one)."""
        policy = self.policy
        modules = [policy.mlp_extractor.policy_net, policy.action_net]
        if not policy.share_features_extractor:
            modules.append(policy.pi_features_extractor)
        return [p for m in modules for p in m.parameters()]

    def _train_frozen_actor(self) -> None:
        """The authors' warm-up: the full loss, with the actor's layers frozen, so V(s) and log σ
        learn while π's mean stays π_k^0's."""
        frozen = self._actor_parameters()
        for p in frozen:
            p.requires_grad_(False)
        try:
            self._train_ppo("value_warmup")
        finally:
            for p in frozen:
                p.requires_grad_(True)
        self.warmup_steps_done += self.rollout_steps

    def _train_ppo(self, phase: str) -> None:
        """SB3's ``PPO.train`` with ``λ · kl_to_ref`` added to the loss."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        kl_coef = self.current_kl_coef()

        pg_losses, value_losses, entropy_losses, kl_to_refs, clip_fractions = [], [], [], [], []
        continue_training = True
        reference = self._reference_on_buffer()
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rows, rollout_data in self._minibatches():
                obs, actions = rollout_data.observations, rollout_data.actions
                values, distribution = values_and_distribution(self.policy, obs)
                log_prob = distribution.log_prob(actions)
                entropy = distribution.entropy()

                # ---- clipped surrogate on (per-minibatch normalised) advantages
                advantages = rollout_data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - rollout_data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()

                # ---- value loss against the TD(λ) returns, optionally clipped
                values_pred = values
                if clip_range_vf is not None:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = F.mse_loss(rollout_data.returns, values_pred)
                entropy_loss = -th.mean(entropy)

                # ---- the added term (Eq. 7): λ · KL(π_ref ‖ π), averaged over the states
                # (with λ = 0 it is only logged, so the update is SB3's PPO's to the bit)
                with th.set_grad_enabled(kl_coef > 0 and th.is_grad_enabled()):
                    ref = Normal(reference.loc[rows], reference.scale[rows])
                    kl_to_ref = gaussian_kl(ref, distribution.distribution,
                                            self.kl_reduction).mean()
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if kl_coef > 0:
                    loss = loss + kl_coef * kl_to_ref

                # ---- approx_kl (old → new policy) for logging and SB3's target_kl early stop
                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl = th.mean((th.exp(log_ratio) - 1) - log_ratio).item()
                approx_kl_divs.append(approx_kl)
                if self.target_kl is not None and approx_kl > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl}")
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

                pg_losses.append(policy_loss.item())
                value_losses.append(value_loss.item())
                entropy_losses.append(entropy_loss.item())
                kl_to_refs.append(kl_to_ref.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())

            self._n_updates += 1
            if not continue_training:
                break

        if self.kl_schedule == "ema" and phase == "ppo":
            # π_ref ← α·π_ref + (1 − α)·π, i.e. SB3's polyak_update with τ = 1 − α
            tau = 1 - self.ema_alpha
            polyak_update(self.policy.parameters(), self.ref_policy.parameters(), tau)

        buffer = self.rollout_buffer
        explained_var = explained_variance(buffer.values.flatten(), buffer.returns.flatten())
        self._append_curve(
            phase,
            kl_to_ref=float(np.mean(kl_to_refs)) if kl_to_refs else None,
            kl_coef=kl_coef,
            approx_kl=float(np.mean(approx_kl_divs)),
            entropy=-float(np.mean(entropy_losses)) if entropy_losses else None,
            explained_variance=float(explained_var),
        )
        record = self.logger.record
        if pg_losses:  # empty only if target_kl stopped the first minibatch
            record("train/entropy_loss", np.mean(entropy_losses))
            record("train/policy_gradient_loss", np.mean(pg_losses))
            record("train/value_loss", np.mean(value_losses))
            record("train/kl_to_ref", np.mean(kl_to_refs))
            record("train/clip_fraction", np.mean(clip_fractions))
            record("train/loss", loss.item())
        record("train/approx_kl", np.mean(approx_kl_divs))
        record("train/kl_coef", kl_coef)
        record("train/explained_variance", explained_var)
        if hasattr(self.policy, "log_std"):
            record("train/std", th.exp(self.policy.log_std).mean().item())
        record("train/n_updates", self._n_updates, exclude="tensorboard")
        record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            record("train/clip_range_vf", clip_range_vf)

    def _flatten_buffer(self) -> None:
        """The rollout buffer's arrays as one row per (step, env), as its ``get`` makes them
        on its first call (once per rollout)."""
        buffer = self.rollout_buffer
        if not buffer.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages",
                         "returns"):
                buffer.__dict__[name] = buffer.swap_and_flatten(buffer.__dict__[name])
            buffer.generator_ready = True

    def _minibatches(self):
        """``rollout_buffer.get(batch_size)``'s minibatches (the same permutation drawn from
        NumPy's generator, the same samples), each with its rows of the flattened buffer."""
        buffer = self.rollout_buffer
        rows = buffer.buffer_size * buffer.n_envs
        indices = np.random.permutation(rows)
        self._flatten_buffer()
        for start in range(0, rows, self.batch_size):
            batch = indices[start:start + self.batch_size]
            yield th.as_tensor(batch), buffer._get_samples(batch)

    def _reference_on_buffer(self) -> Normal:
        """π_ref(·|s) on every state of the rollout buffer, in one forward pass: π_ref does not
        move during an update, so each minibatch takes its rows instead of a pass of its own."""
        self._flatten_buffer()
        obs = th.as_tensor(self.rollout_buffer.observations).to(self.device)
        with th.no_grad():
            return self.ref_policy.get_distribution(obs).distribution

    def _append_curve(self, phase: str, **values: float | None) -> None:
        """One point of the training curve per iteration (``kl_history``, plain JSON values)."""
        rewards = [info["r"] for info in self.ep_info_buffer or []]
        self.kl_history.append(
            {
                "timesteps": int(self.num_timesteps),
                "phase": phase,
                "ep_rew_mean": float(np.mean(rewards)) if rewards else None,
                **values,
            }
        )

    def _train_value_only(self) -> None:
        """Value warm-up (App. D): fit V(s) to this rollout's returns; the policy does not move.

        Only the value path (``predict_values``) enters the loss, so the actor's parameters get no
        gradient and Adam leaves them as they are.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        value_losses = []
        for _ in range(self.n_epochs):
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                values = self.policy.predict_values(rollout_data.observations).flatten()
                value_loss = F.mse_loss(rollout_data.returns, values)
                self.policy.optimizer.zero_grad()
                value_loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                value_losses.append(value_loss.item())
        self.warmup_steps_done += self.rollout_buffer.buffer_size * self.rollout_buffer.n_envs
        buffer = self.rollout_buffer
        explained_var = explained_variance(buffer.values.flatten(), buffer.returns.flatten())
        self._append_curve("value_warmup", value_loss=float(np.mean(value_losses)),
                           explained_variance=float(explained_var))
        self.logger.record("train/value_warmup_loss", np.mean(value_losses))
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/value_warmup_steps", self.warmup_steps_done)


def make_kl_ppo(
    env: gym.Env | VecEnv,
    init_policy: ActorCriticPolicy,
    config: KLPPOConfig | None = None,
    value_policy: ActorCriticPolicy | None = None,
) -> KLPPO:
    """A :class:`KLPPO` starting from ``init_policy`` (the BC policy), ready to ``learn()``;
    with ``value_policy``, V(s) starts from that policy's value function
    (:meth:`KLPPO.take_value_from`) instead of ``config.value_init``'s.

    A ``gym.Env`` with dict observations is wrapped in ``FlattenObservation`` (the project's one
    layout, :mod:`irpo_train.policy.spaces`); a ``VecEnv`` must already give flat observations.
    """
    config = config or KLPPOConfig()
    th.set_num_threads(config.num_threads)
    if isinstance(env, gym.Env) and isinstance(env.observation_space, spaces.Dict):
        check_sorted(env.observation_space)
        env = gym.wrappers.FlattenObservation(env)
    model = KLPPO(
        "MlpPolicy",
        env,
        init_policy=init_policy,
        kl_coef=config.kl_coef,
        kl_schedule=config.kl_schedule,
        kl_reduction=config.kl_reduction,
        ema_alpha=config.ema_alpha,
        value_warmup_steps=config.value_warmup_steps,
        warmup_mode=config.warmup_mode,
        log_std_floor=config.log_std_floor,
        value_init=config.value_init,
        rollout_in_groups=config.rollout_in_groups,
        update_threads=config.update_threads,
        fused_adam=config.fused_adam,
        **ppo_kwargs(config),
    )
    if value_policy is not None:
        model.take_value_from(value_policy)
    model.set_logger(quiet_logger(config.verbose))
    return model


def quiet_logger(verbose: int = 0):
    """SB3's logger writing nowhere (or to stdout with ``verbose``): SB3's own default makes an
    empty ``SB3-<time>`` folder in the temp directory at every ``learn()``."""

    return Logger(None, [HumanOutputFormat(sys.stdout)] if verbose >= 1 else [])


def ppo_kwargs(config: KLPPOConfig) -> dict:
    """The plain SB3 ``PPO`` arguments of ``config`` (everything but the KL term's)."""
    learning_rate: float | LinearSchedule = config.learning_rate
    if config.lr_schedule == "linear":  # SB3 calls it with the progress remaining, 1 -> 0
        learning_rate = LinearSchedule(config.learning_rate, 0.0, 1.0)
    return {
        "learning_rate": learning_rate,
        "n_steps": config.n_steps,
        "batch_size": config.batch_size,
        "n_epochs": config.n_epochs,
        "gamma": config.gamma,
        "gae_lambda": config.gae_lambda,
        "ent_coef": config.ent_coef,
        "clip_range": config.clip_range,
        "vf_coef": config.vf_coef,
        "max_grad_norm": config.max_grad_norm,
        "use_sde": config.use_sde,
        "normalize_advantage": config.normalize_advantage,
        "seed": config.seed,
        "device": config.device,
        "verbose": config.verbose,
    }


def train_kl_ppo(
    env: gym.Env | VecEnv,
    init_policy: ActorCriticPolicy,
    config: KLPPOConfig | None = None,
    callback: BaseCallback | list[BaseCallback] | None = None,
) -> KLPPO:
    """Eq. 7 end to end: :func:`make_kl_ppo` then ``learn(config.total_timesteps)``."""
    config = config or KLPPOConfig()
    model = make_kl_ppo(env, init_policy, config)
    return model.learn(model.learn_timesteps(config.total_timesteps), callback=callback)
