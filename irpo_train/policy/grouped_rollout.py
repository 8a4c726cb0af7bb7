"""PPO rollouts collected where the envs step: each process runs its group's whole rollout with
a NumPy copy of the policy and sends it back once, instead of one round trip per env step.

SB3's ``collect_rollouts`` asks the policy for actions after every env step, so every env
process waits for the main process at each step (its forward pass, the rollout buffer, the
pipes). Here a rollout of ``n`` steps is one message each way per process: the main process
steps its own group while the workers step theirs, each with :class:`NumpyPolicy`, and the main
process then replays the steps in order, as SB3 would have seen them:

- the reward normaliser (``VecNormalize``, rewards only) is updated and applied step by step;
- a truncated episode's reward gets ``γ · V(s_terminal)`` (V computed where the env stepped);
- callbacks see every step (``on_step``) after the rollout, episode infos reach the logger;
- the buffer gets the observations, the unclipped actions, values and log-probabilities.

The exploration noise comes from torch's generator in the main process, as SB3 draws it: gSDE's
per-env matrices once per rollout (``reset_noise``), a state-independent σ's standard normals
for every step of the rollout at its start. Each env's forward pass is its own (one row), so a
run gives the same numbers for any number of processes. The NumPy forward pass agrees with the
torch policy's to float32 rounding (a test checks it), not to the bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    StateDependentNoiseDistribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize
from torch import nn

from irpo_train.policy.policy_io import ObsNormalizer


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, np.float32(0))


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, np.float32(0))))


def _leaky_relu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.float32(0.01) * x)


_NUMPY_ACTIVATIONS: dict[type[nn.Module], Callable[[np.ndarray], np.ndarray]] = {
    nn.Tanh: np.tanh, nn.ReLU: _relu, nn.ELU: _elu, nn.LeakyReLU: _leaky_relu,
}
"""Module-level functions (not lambdas): a :class:`NumpyPolicy` pickles to the env processes."""
_LOG_SQRT_2PI = 0.5 * np.log(2 * np.pi)

Layer = tuple[np.ndarray, np.ndarray] | Callable[[np.ndarray], np.ndarray]


def _numpy_layers(module: nn.Module) -> list[Layer]:
    """A ``Linear`` or a flat ``nn.Sequential`` of ``Linear`` and activation modules as (Wᵀ, b)
    pairs and functions; ``TypeError`` for anything else."""
    layers: list[Layer] = []
    for part in list(module) if isinstance(module, nn.Sequential) else [module]:
        if isinstance(part, nn.Linear):
            layers.append((part.weight.detach().cpu().numpy().T.copy(),
                           part.bias.detach().cpu().numpy().copy()))
        elif type(part) in _NUMPY_ACTIVATIONS and (type(part) is not nn.LeakyReLU
                                                   or part.negative_slope == 0.01):
            layers.append(_NUMPY_ACTIVATIONS[type(part)])
        else:
            raise TypeError(f"no NumPy form for {type(part).__name__}")
    return layers


def _run(layers: list[Layer], x: np.ndarray) -> np.ndarray:
    for layer in layers:
        x = x @ layer[0] + layer[1] if isinstance(layer, tuple) else layer(x)
    return x


@dataclass
class NumpyPolicy:
    """An SB3 ``ActorCriticPolicy``'s action, value and log-probability in NumPy, one env (one
    observation) at a time: the project's one NumPy forward pass, torch's
    (:mod:`irpo_train.policy.forward`) in NumPy (with no noise, ``act`` gives π's mean, SB3's
    ``mode()``). Plain arrays and functions: it pickles to the worker
    processes."""

    normalizer: tuple[np.ndarray, np.ndarray, float] | None
    actor: list[Layer]
    critic: list[Layer]
    action_head: tuple[np.ndarray, np.ndarray]
    value_head: tuple[np.ndarray, np.ndarray]
    sde: bool
    std: np.ndarray
    """gSDE: σ per latent feature and action (``get_std(log_std)``); else σ per action."""
    epsilon: float
    low: np.ndarray
    high: np.ndarray

    def __post_init__(self) -> None:
        self.variance = self.std * self.std
        self.log_norm = np.float32(self.low.size * _LOG_SQRT_2PI)

    @classmethod
    def of(cls, policy: ActorCriticPolicy) -> NumpyPolicy | None:
        """The policy's NumPy copy, or None when it has parts this form does not cover (a
        features extractor other than flattening or the project's observation normaliser,
        separate extractors, a squashed or non-Gaussian action distribution)."""
        dist = policy.action_dist
        extractor = policy.features_extractor
        if not policy.share_features_extractor or policy.squash_output:
            return None
        if not isinstance(dist, DiagGaussianDistribution | StateDependentNoiseDistribution):
            return None
        if isinstance(dist, StateDependentNoiseDistribution) and dist.learn_features:
            return None
        if isinstance(extractor, ObsNormalizer):
            normalizer = (extractor.mean.cpu().numpy().copy(), extractor.std.cpu().numpy().copy(),
                          float(extractor.clip))
        elif type(extractor) is FlattenExtractor:
            normalizer = None
        else:
            return None
        try:
            actor = _numpy_layers(policy.mlp_extractor.policy_net)
            critic = _numpy_layers(policy.mlp_extractor.value_net)
        except TypeError:
            return None
        sde = isinstance(dist, StateDependentNoiseDistribution)
        with th.no_grad():
            std = dist.get_std(policy.log_std) if sde else policy.log_std.exp()
        action_net, value_net = policy.action_net, policy.value_net
        space = policy.action_space
        return cls(normalizer=normalizer, actor=actor, critic=critic,
                   action_head=_numpy_layers(action_net)[0],  # type: ignore[arg-type]
                   value_head=_numpy_layers(value_net)[0],  # type: ignore[arg-type]
                   sde=sde, std=std.cpu().numpy().astype(np.float32),
                   epsilon=float(getattr(dist, "epsilon", 0.0)),
                   low=np.asarray(space.low, np.float32), high=np.asarray(space.high, np.float32))

    def _features(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        if self.normalizer is not None:
            mean, std, clip = self.normalizer
            x = np.clip((x - mean) / std, -clip, clip)
        return x

    def _value(self, x: np.ndarray) -> float:
        latent = _run(self.critic, x)
        return float((latent @ self.value_head[0] + self.value_head[1])[0, 0])

    def value(self, obs: np.ndarray) -> float:
        """V(s) of one observation."""
        return self._value(self._features(obs))

    def act(self, obs: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, float, float]:
        """(action, V(s), log π(action|s)) of one observation::

            gSDE:  a = μ(s) + z(s)·E,  σ_j(s)² = Σ_k z_k(s)² σ_kj² + ε   (``noise`` = E)
            else:  a = μ(s) + σ ⊙ n                                      (``noise`` = n ~ N(0, I))
            log π(a|s) = Σ_j −(a_j − μ_j)² / (2 σ_j²) − log σ_j − ½ log 2π

        with z the actor's last latent layer; the action is not clipped (the buffer keeps it
        as sampled; the env gets it clipped)."""
        x = self._features(obs)
        latent = _run(self.actor, x)
        mean = latent @ self.action_head[0] + self.action_head[1]
        if self.sde:
            deviation = latent @ noise
            sigma = np.sqrt((latent * latent) @ self.variance + self.epsilon)
        else:
            sigma = self.std.reshape(1, -1)
            deviation = sigma * noise.reshape(1, -1)
        z = deviation / sigma
        log_prob = -0.5 * float(np.vdot(z, z)) - float(np.log(sigma).sum()) - self.log_norm
        return (mean + deviation)[0].astype(np.float32), self._value(x), float(log_prob)


@dataclass
class GroupRollout:
    """One group's ``n`` steps: arrays indexed [step, env of the group]."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    values: np.ndarray
    log_probs: np.ndarray
    infos: list[list[dict[str, Any]]]
    last_obs: np.ndarray


def collect_group(venv: DummyVecEnv, policy: NumpyPolicy, last_obs: np.ndarray,
                  noise: np.ndarray, n_steps: int) -> GroupRollout:
    """``n_steps`` steps of every env of ``venv`` from ``last_obs`` (one per env) with
    ``policy``. ``noise``: gSDE, one matrix per env; else one standard normal per step, env and
    action. A truncated episode's info gets ``terminal_value``, V of its last observation."""
    k = venv.num_envs
    obs = np.asarray(last_obs, dtype=np.float32)
    shape = obs.shape[1:]
    out = GroupRollout(
        observations=np.zeros((n_steps, k, *shape), np.float32),
        actions=np.zeros((n_steps, k, policy.low.size), np.float32),
        rewards=np.zeros((n_steps, k), np.float32), dones=np.zeros((n_steps, k), bool),
        values=np.zeros((n_steps, k), np.float32), log_probs=np.zeros((n_steps, k), np.float32),
        infos=[], last_obs=obs)
    for t in range(n_steps):
        out.observations[t] = obs
        for i in range(k):
            action, value, log_prob = policy.act(obs[i], noise[i] if policy.sde else noise[t, i])
            out.actions[t, i], out.values[t, i], out.log_probs[t, i] = action, value, log_prob
        obs, infos = step_group(venv, np.clip(out.actions[t], policy.low, policy.high),
                                out.rewards[t], out.dones[t])
        for info in infos:
            terminal = info.pop("terminal_observation", None)  # not needed past here: keep
            if terminal is not None and info["TimeLimit.truncated"]:  # the pipe light
                info["terminal_value"] = policy.value(terminal)
        out.infos.append(infos)
    out.last_obs = obs
    return out


def step_group(venv: DummyVecEnv, actions: np.ndarray, rewards: np.ndarray,
               dones: np.ndarray) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """``venv.step(actions)`` as ``DummyVecEnv.step_wait`` does it (a finished episode's env is
    reset, its info gets ``TimeLimit.truncated`` and ``terminal_observation``), writing the
    rewards and dones into the given rows, with each info copied flat: ``DummyVecEnv`` deep-copies
    every info at every step."""
    obs = np.empty((venv.num_envs, *venv.observation_space.shape), np.float32)
    infos = []
    for i, env in enumerate(venv.envs):
        obs[i], rewards[i], terminated, truncated, info = env.step(actions[i])
        info = dict(info)
        dones[i] = terminated or truncated
        info["TimeLimit.truncated"] = truncated and not terminated
        if dones[i]:
            info["terminal_observation"] = obs[i].copy()
            obs[i], venv.reset_infos[i] = env.reset()
        infos.append(info)
    return obs, infos


# --------------------------------------------------------------------------- the PPO side


def grouped_env(env: VecEnv) -> tuple[VecEnv, VecNormalize | None] | None:
    """The envs under ``env`` that can collect grouped rollouts, with the reward normaliser
    above them: a ``DummyVecEnv`` or a process group, alone or under a ``VecNormalize`` that
    normalises rewards only. None for any other stack (SB3's own rollout then runs).

    A process group is any VecEnv with a ``rollout(policy, last_obs, noise, n_steps)`` method
    (:class:`irpo_train.envs.vec_env.ProcessGroupVecEnv`), which this module does not import."""
    norm = env if isinstance(env, VecNormalize) else None
    base = env.venv if norm is not None else env
    if norm is not None and norm.norm_obs:
        return None
    if type(base) is DummyVecEnv or callable(getattr(base, "rollout", None)):
        return base, norm
    return None


def draw_noise(model, n_steps: int) -> np.ndarray:
    """The rollout's exploration noise from torch's generator, as SB3 draws it: gSDE's per-env
    matrices (``reset_noise``; one env uses the single matrix, as SB3's ``get_noise`` does),
    else standard normals for every step, env and action."""
    policy, n_envs = model.policy, model.env.num_envs
    if model.use_sde:
        policy.reset_noise(n_envs)
        dist = policy.action_dist
        mats = dist.exploration_mat[None] if n_envs == 1 else dist.exploration_matrices
        return mats.detach().cpu().numpy().astype(np.float32)
    shape = (n_steps, n_envs, *policy.action_space.shape)
    return th.randn(shape).cpu().numpy().astype(np.float32)


def normalized_step_rewards(norm: VecNormalize | None, rewards: np.ndarray,
                            dones: np.ndarray) -> np.ndarray:
    """One step's rewards through the reward normaliser, as its ``step_wait`` does: update the
    running return and its statistics, scale, then zero the return of finished episodes."""
    if norm is None:
        return rewards.astype(np.float32)
    if norm.training:
        norm._update_reward(rewards)
    scaled = norm.normalize_reward(rewards)
    norm.old_reward = rewards
    norm.returns[dones] = 0
    return scaled


def collect_grouped(model, env: VecEnv, callback, rollout_buffer, n_rollout_steps: int
                    ) -> bool | None:
    """SB3's ``collect_rollouts`` for ``model`` (a PPO) with every group's steps run where its
    envs are (:func:`collect_group`), then replayed in order into the buffer and the callbacks.
    Returns what SB3's returns (False: a callback stopped the run), or None when the env stack
    or the policy is not one this path covers (:func:`grouped_env`, :meth:`NumpyPolicy.of`)."""
    stack = grouped_env(env)
    policy = NumpyPolicy.of(model.policy)
    if stack is None or policy is None or (model.use_sde and model.sde_sample_freq > 0) \
            or not isinstance(model._last_obs, np.ndarray):
        return None
    base, norm = stack
    model.policy.set_training_mode(False)
    rollout_buffer.reset()
    noise = draw_noise(model, n_rollout_steps)
    callback.on_rollout_start()
    if isinstance(base, DummyVecEnv):
        parts = [collect_group(base, policy, model._last_obs, noise, n_rollout_steps)]
    else:
        parts = base.rollout(policy, model._last_obs, noise, n_rollout_steps)
    run = merge_groups(parts)
    starts = np.asarray(model._last_episode_starts, dtype=bool)
    for t in range(n_rollout_steps):
        dones, infos = run.dones[t], run.infos[t]
        rewards = normalized_step_rewards(norm, run.rewards[t], dones)
        model.num_timesteps += env.num_envs
        callback.update_locals({"rewards": rewards, "dones": dones, "infos": infos,
                                "n_steps": t})
        if not callback.on_step():
            return False
        model._update_info_buffer(infos, dones)
        for idx, info in enumerate(infos):
            if dones[idx] and "terminal_value" in info:
                rewards[idx] += model.gamma * info["terminal_value"]
        rollout_buffer.observations[t] = run.observations[t]
        rollout_buffer.actions[t] = run.actions[t]
        rollout_buffer.rewards[t] = rewards
        rollout_buffer.episode_starts[t] = starts
        rollout_buffer.values[t] = run.values[t]
        rollout_buffer.log_probs[t] = run.log_probs[t]
        starts = dones
    rollout_buffer.pos, rollout_buffer.full = n_rollout_steps, True
    model._last_obs, model._last_episode_starts = run.last_obs, starts
    if norm is not None:
        norm.old_obs = run.last_obs
    with th.no_grad():
        values = model.policy.predict_values(obs_as_tensor(run.last_obs, model.device))
    rollout_buffer.compute_returns_and_advantage(last_values=values, dones=starts)
    callback.update_locals({"values": values, "dones": starts})
    callback.on_rollout_end()
    return True


def merge_groups(parts: list[GroupRollout]) -> GroupRollout:
    """The groups' rollouts side by side, in env order."""
    if len(parts) == 1:
        return parts[0]
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=1)
    infos = [[info for p in parts for info in p.infos[t]] for t in range(len(parts[0].infos))]
    return GroupRollout(observations=cat("observations"), actions=cat("actions"),
                        rewards=cat("rewards"), dones=cat("dones"), values=cat("values"),
                        log_probs=cat("log_probs"), infos=infos,
                        last_obs=np.concatenate([p.last_obs for p in parts]))
