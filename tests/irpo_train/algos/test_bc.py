"""BC (Eq. 6): the loss term by term, the training curve, the checkpoint choice, input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from irpo_data.base.errors import InvalidData
from irpo_train.algos.bc import bc_loss, train_bc
from irpo_train.policy.policy_io import ObsNormalizer, build_policy, new_spec
from irpo_train.policy.spaces import flatten_obs
from irpo_train.task.bc_config import BCConfig

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def linear_demos(n: int, seed: int = 0, noise: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A demonstrator a = clip(W s) + noise: learnable, with a known floor on the NLL."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    w = np.array([[0.5, -0.3, 0.2], [0.1, 0.4, -0.5]], np.float32)
    actions = np.clip(obs @ w.T + noise * rng.normal(size=(n, 2)), -1, 1).astype(np.float32)
    return obs, actions


def hand_loss(policy, obs, actions, ent_weight, l2_weight, use_sde):
    """Eq. 6 + Table 7 regularisers written out in float64 numpy from the raw weights."""
    w = {k: v.detach().double().numpy() for k, v in policy.state_dict().items()}
    hidden = np.tanh(
        obs @ w["mlp_extractor.policy_net.0.weight"].T + w["mlp_extractor.policy_net.0.bias"]
    )
    mean = hidden @ w["action_net.weight"].T + w["action_net.bias"]
    if use_sde:  # gSDE: variance = latent² · exp(log_std)² (+ SB3's epsilon)
        std = np.sqrt(hidden**2 @ np.exp(w["log_std"]) ** 2 + 1e-6)
    else:
        std = np.broadcast_to(np.exp(w["log_std"]), mean.shape)
    log_prob = (
        -((actions - mean) ** 2) / (2 * std**2) - np.log(std) - 0.5 * math.log(2 * math.pi)
    ).sum(axis=1)
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + np.log(std)).sum(axis=1)
    l2 = 0.5 * sum((p.detach().double().numpy() ** 2).sum() for p in policy.parameters())
    return -log_prob.mean() - ent_weight * entropy.mean() + l2_weight * l2


@pytest.mark.parametrize("use_sde", [False, True])
def test_bc_loss_equals_hand_computation(use_sde):
    th.manual_seed(3)
    policy = build_policy(new_spec(OBS, ACT, net_arch=[4], use_sde=use_sde, log_std_init=-0.5))
    obs, actions = linear_demos(5)
    terms = bc_loss(policy, th.as_tensor(obs), th.as_tensor(actions), 1e-2, 1e-3)
    expected = hand_loss(
        policy, obs.astype(np.float64), actions.astype(np.float64), 1e-2, 1e-3, use_sde
    )
    assert terms.loss.item() == pytest.approx(expected, rel=1e-5)


def test_train_bc_fits_and_keeps_the_best_validation_epoch():
    obs, actions = linear_demos(3000)
    seen = []
    config = BCConfig(epochs=8, net_arch=[64, 64], use_sde=False, lr=3e-3, val_fraction=0.2)
    policy, result = train_bc(obs, actions, OBS, ACT, config, progress=seen.append)

    assert [e.epoch for e in result.history] == list(range(1, 9)) == [e.epoch for e in seen]
    assert result.n_train + result.n_val == 3000 and result.n_val == 600
    val = [e.val_nll for e in result.history]
    assert result.best_epoch == int(np.argmin(val)) + 1
    assert result.best_val_nll == min(val)
    assert result.history[-1].train_nll < result.history[0].train_nll  # it learns

    # the returned policy is the best epoch's (its NLL on the split it was chosen by matches)
    order = np.random.default_rng(config.seed).permutation(3000)
    val_idx = order[:600]
    with th.no_grad():
        dist = policy.get_distribution(th.as_tensor(obs[val_idx]))
        nll = -dist.log_prob(th.as_tensor(actions[val_idx])).mean().item()
    assert nll == pytest.approx(result.best_val_nll, rel=1e-5)
    predicted, _ = policy.predict(obs[:200], deterministic=True)
    assert np.abs(predicted - actions[:200]).mean() < 0.1


def test_observation_normalisation_is_part_of_the_policy():
    obs, actions = linear_demos(500)
    shifted = obs * 50 + 300  # attitude-like scales
    policy, _ = train_bc(shifted, actions, OBS, ACT, BCConfig(epochs=1, net_arch=[8]))
    extractor = policy.features_extractor
    assert isinstance(extractor, ObsNormalizer)
    assert np.allclose(extractor.mean.numpy(), shifted.mean(axis=0), rtol=0.05)
    assert "features_extractor.mean" in policy.state_dict()

    raw, _ = train_bc(obs, actions, OBS, ACT, BCConfig(epochs=1, net_arch=[8], normalize_obs=False))
    assert not isinstance(raw.features_extractor, ObsNormalizer)


def test_dict_observation_space_is_flattened_in_sorted_key_order():
    rng = np.random.default_rng(0)
    dict_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (2,), np.float32),
            "desired_goal": spaces.Box(-1, 1, (1,), np.float32),
            "achieved_goal": spaces.Box(-1, 1, (1,), np.float32),
        }
    )
    batch = {
        k: rng.uniform(-1, 1, (64, s.shape[0])).astype(np.float32)
        for k, s in dict_space.spaces.items()
    }
    obs = flatten_obs(batch)
    actions = np.clip(obs[:, :2], -1, 1)
    policy, _ = train_bc(obs, actions, dict_space, ACT, BCConfig(epochs=1, net_arch=[8]))
    assert policy.observation_space.shape == (4,)


def test_out_of_bounds_actions_are_clipped_and_counted():
    obs, actions = linear_demos(100)
    actions[:7, 0] = 3.0
    _, result = train_bc(obs, actions, OBS, ACT, BCConfig(epochs=1, net_arch=[8]))
    assert result.actions_clipped == 7


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda o, a: (np.where(np.arange(len(o))[:, None] == 3, np.nan, o), a), "NaN"),
        (lambda o, a: (o[:, :2], a), "shape"),
        (lambda o, a: (o, a[:-1]), "do not fit"),
        (lambda o, a: (o[:1], a[:1]), "too few"),
    ],
)
def test_bad_inputs_raise_invalid_data(mutate, message):
    obs, actions = mutate(*linear_demos(50))
    with pytest.raises(InvalidData, match=message):
        train_bc(obs, actions, OBS, ACT, BCConfig(epochs=1, net_arch=[8]))


@pytest.mark.parametrize(
    "kwargs", [{"l2_weight": -1.0}, {"batch_size": 0}, {"val_fraction": 1.0}, {"epochs": -1}]
)
def test_bad_config_raises_invalid_data(kwargs):
    with pytest.raises(InvalidData, match="BCConfig"):
        BCConfig(**kwargs)


def test_same_data_and_seed_give_bit_identical_weights():
    """A version trained on twice is the same policy (the store then gives it the same id)."""
    obs, actions = linear_demos(600)
    config = BCConfig(net_arch=[16, 16], epochs=3, batch_size=64, seed=3)
    first, _ = train_bc(obs, actions, OBS, ACT, config)
    second, _ = train_bc(obs, actions, OBS, ACT, config)
    other, _ = train_bc(obs, actions, OBS, ACT, BCConfig(**{**config.__dict__, "seed": 4}))
    a, b, c = first.state_dict(), second.state_dict(), other.state_dict()
    assert all(th.equal(a[k], b[k]) for k in a)
    assert not all(th.equal(a[k], c[k]) for k in a)


def test_zero_epochs_keep_the_initial_weights_with_the_data_s_normaliser():
    """BC for 0 epochs: a start for PPO from scratch, observations still standardised."""
    import torch as th

    obs, actions = linear_demos(50)
    config = BCConfig(epochs=0, net_arch=[8], val_fraction=0.0)
    policy, result = train_bc(obs, actions, OBS, ACT, config)
    th.manual_seed(config.seed)
    again, _ = train_bc(obs, actions, OBS, ACT, BCConfig(epochs=0, net_arch=[8],
                                                          val_fraction=0.0))
    a, b = policy.state_dict(), again.state_dict()
    assert all(th.equal(a[k], b[k]) for k in a) and result.history == []
