"""The torch forward pass written once (:mod:`irpo_train.policy.forward`) is SB3's own, bit for
bit: π's mean as ``predict(deterministic=True)`` acts it, and V(s) with π(·|s) as
``evaluate_actions`` gives them (NumPy's copy is held to it in ``test_grouped_rollout.py``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from irpo_train.policy.forward import mean_action, values_and_distribution
from irpo_train.policy.policy_io import build_policy, new_spec


@pytest.mark.parametrize("use_sde", [True, False])
@pytest.mark.parametrize("normalized", [True, False])
def test_the_deterministic_actor_equals_sb3_predict_bit_for_bit(use_sde, normalized):
    from irpo_train.policy.forward import plain_mean
    from irpo_train.rollouts.rollout import PolicyActor

    obs_space = gym.spaces.Box(-5.0, 5.0, (9,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    rng = np.random.default_rng(0)
    stats = {"obs_mean": rng.normal(size=9), "obs_std": rng.uniform(0.1, 2, 9)} if normalized \
        else {}
    th.manual_seed(0)
    policy = build_policy(new_spec(obs_space, act_space, net_arch=[64, 64], use_sde=use_sde,
                                   **stats))
    with th.no_grad():  # large weights, so that some actions are clipped
        policy.action_net.weight.mul_(1000)
    actor = PolicyActor(policy, deterministic=True)
    assert plain_mean(policy) and actor._mean is mean_action
    observations = rng.uniform(-5, 5, (300, 9)).astype(np.float32)
    fast = np.stack([actor(o) for o in observations])
    slow = np.stack([policy.predict(o, deterministic=True)[0] for o in observations])
    assert fast.dtype == slow.dtype and fast.shape == slow.shape == (300, 3)
    assert np.array_equal(fast, slow)
    assert (np.abs(fast) == 1).any() and (np.abs(fast) < 1).any()  # clipped and not
    float64 = observations[:5].astype(np.float64)  # the dtype is cast as predict casts it
    assert np.array_equal(np.stack([actor(o) for o in float64]),
                          np.stack([policy.predict(o, deterministic=True)[0] for o in float64]))


@pytest.mark.parametrize("net_arch", [[64, 64], {"pi": [32, 16], "vf": [8]}],
                         ids=["64x64", "pi-vf"])
@pytest.mark.parametrize("use_sde", [True, False], ids=["sde", "plain"])
@pytest.mark.parametrize("shared", [True, False], ids=["shared", "separate"])
def test_values_and_distribution_are_evaluate_actions_bit_for_bit(net_arch, use_sde, shared):
    """PPO's update takes V(s), log π(a|s) and the entropy from this pass: exactly what SB3's
    ``evaluate_actions`` gives, with a shared features extractor and with separate ones."""
    obs_space = gym.spaces.Box(-5.0, 5.0, (6,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    th.manual_seed(4)
    policy = build_policy(new_spec(obs_space, act_space, net_arch=net_arch, use_sde=use_sde))
    if not shared:  # SB3's own separate extractors, of the same flattening
        from stable_baselines3.common.policies import ActorCriticPolicy

        th.manual_seed(4)
        policy = ActorCriticPolicy(obs_space, act_space, lambda _: 1e-4, net_arch=net_arch,
                                   use_sde=use_sde, share_features_extractor=False)
    obs = th.as_tensor(np.random.default_rng(5).uniform(-5, 5, (50, 6)).astype(np.float32))
    actions = th.as_tensor(np.random.default_rng(6).uniform(-1, 1, (50, 2)).astype(np.float32))
    values, distribution = values_and_distribution(policy, obs)
    sb3_values, sb3_log_prob, sb3_entropy = policy.evaluate_actions(obs, actions)
    assert th.equal(values, sb3_values.flatten())
    assert th.equal(distribution.log_prob(actions), sb3_log_prob)
    assert th.equal(distribution.entropy(), sb3_entropy)
    values.sum().backward()  # with gradients, as PPO's loss takes them
    assert policy.value_net.weight.grad is not None
