"""The torch forward pass of an SB3 ``ActorCriticPolicy``, written once.

PPO's update (:meth:`irpo_train.algos.kl_ppo.KLPPO.train`) takes V(s) and π(·|s) from
:func:`values_and_distribution`; a deterministic rollout takes π's mean from
:func:`mean_action`. Both are SB3's own operations (features, the MLP's two latents, the two
heads), without the wrappers that cost more than the network on one observation.
:class:`irpo_train.policy.grouped_rollout.NumpyPolicy` is the same pass in NumPy, held equal to
this one by a test.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    Distribution,
    StateDependentNoiseDistribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel


def latents(policy: ActorCriticPolicy, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """(actor latent, critic latent) of a batch of observations, as
    ``ActorCriticPolicy.evaluate_actions`` computes them (shared features computed once)."""
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        return policy.mlp_extractor(features)
    return (policy.mlp_extractor.forward_actor(features[0]),
            policy.mlp_extractor.forward_critic(features[1]))


def values_and_distribution(policy: ActorCriticPolicy, obs: th.Tensor
                            ) -> tuple[th.Tensor, Distribution]:
    """V(s) and π(·|s) from one forward pass (``evaluate_actions``'s body, with gradients)."""
    latent_pi, latent_vf = latents(policy, obs)
    return policy.value_net(latent_vf).flatten(), policy._get_action_dist_from_latent(latent_pi)


def plain_mean(policy) -> bool:
    """Whether ``policy``'s deterministic action is its Gaussian's mean clipped to a Box (no
    tanh squashing): then :func:`mean_action` computes it without ``predict``'s overhead."""
    return (type(policy) is ActorCriticPolicy and isinstance(policy.action_space, spaces.Box)
            and isinstance(policy.observation_space, spaces.Box) and not policy.squash_output
            and isinstance(policy.action_dist, DiagGaussianDistribution
                           | StateDependentNoiseDistribution))


def mean_action(policy: ActorCriticPolicy, obs: np.ndarray) -> np.ndarray:
    """``policy.predict(obs, deterministic=True)[0]`` of a :func:`plain_mean` policy, bit for
    bit, by the same operations (π's features, the actor latent, the action net, the clip)
    without building the action distribution.

    A rollout's actions stay torch's: NumPy's pass agrees only to float32 rounding, and a
    recorded episode's actions, so its version's id, must be the ones ``predict`` gives."""
    policy.set_training_mode(False)
    x = th.as_tensor(np.array(obs).reshape((-1, *policy.observation_space.shape)),
                     device=policy.device).float()
    with th.no_grad():
        latent = policy.mlp_extractor.forward_actor(
            BaseModel.extract_features(policy, x, policy.pi_features_extractor))
        mean = policy.action_net(latent)
    action = mean.cpu().numpy().reshape((-1, *policy.action_space.shape))
    action = np.clip(action, policy.action_space.low, policy.action_space.high)
    return action.squeeze(axis=0) if np.ndim(obs) == len(policy.observation_space.shape) \
        else action
