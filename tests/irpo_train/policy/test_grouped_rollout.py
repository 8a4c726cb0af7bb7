"""Rollouts collected in groups where the envs step: the NumPy policy against torch's, the same
numbers for 1 and 2 processes, and SB3's rollout loop matched where the two can agree."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from irpo_train.algos.kl_ppo import make_kl_ppo
from irpo_train.envs.vec_env import make_training_env
from irpo_train.policy.forward import mean_action
from irpo_train.policy.grouped_rollout import NumpyPolicy, grouped_env, step_group
from irpo_train.policy.policy_io import build_policy, new_spec
from irpo_train.task.ppo_config import KLPPOConfig

PENDULUM = gym.make("Pendulum-v1")


def policy_of(space_env, use_sde: bool, **spec):
    th.manual_seed(0)
    return build_policy(new_spec(space_env.observation_space, space_env.action_space,
                                 net_arch=[32, 32], use_sde=use_sde, **spec))


@pytest.mark.parametrize("use_sde", [True, False])
@pytest.mark.parametrize("spec", [{}, {"activation": "ReLU", "log_std_init": -1.0},
                                  {"obs_mean": [0.1, -0.2, 0.3], "obs_std": [2.0, 0.5, 1.5]}])
def test_the_numpy_policy_acts_as_the_torch_policy(use_sde, spec):
    policy = policy_of(PENDULUM, use_sde, **spec)
    numpy_policy = NumpyPolicy.of(policy)
    assert numpy_policy is not None
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32) * 3
    if use_sde:
        policy.reset_noise(5)
    with th.no_grad():
        t_obs = th.as_tensor(obs)
        actions, values, log_probs = policy(t_obs)
    dist = policy.action_dist
    for i in range(5):
        if use_sde:
            noise = dist.exploration_matrices[i].detach().numpy()
        else:  # the standard normal that gives torch's action
            sigma = policy.log_std.exp().detach().numpy()
            with th.no_grad():
                mean = policy.get_distribution(t_obs[i:i + 1]).distribution.loc[0].numpy()
            noise = (actions[i].numpy() - mean) / sigma
        action, value, log_prob = numpy_policy.act(obs[i], noise)
        np.testing.assert_allclose(action, actions[i].numpy(), atol=1e-5)
        assert value == pytest.approx(values[i].item(), abs=1e-5)
        assert log_prob == pytest.approx(log_probs[i].item(), abs=1e-4)
        assert numpy_policy.value(obs[i]) == pytest.approx(values[i].item(), abs=1e-5)


ARCHES = [[], [16], [64, 64], {"pi": [32, 16], "vf": [8]}]


@pytest.mark.parametrize("net_arch", ARCHES, ids=["linear", "16", "64x64", "pi-vf"])
@pytest.mark.parametrize("activation", ["Tanh", "ReLU", "ELU", "LeakyReLU"])
@pytest.mark.parametrize("use_sde", [True, False], ids=["sde", "plain"])
@pytest.mark.parametrize("normalized", [True, pytest.param(False, marks=pytest.mark.slow)],
                         ids=["normalized", "raw"])
def test_the_numpy_mean_action_is_torch_s_to_1e_6(net_arch, activation, use_sde, normalized):
    """The NumPy forward pass with no noise is π's mean: SB3's mode() of the distribution, and
    clipped to the action space, what predict(deterministic=True) acts."""
    box = gym.spaces.Box(-5.0, 5.0, (7,), np.float32)
    act = gym.spaces.Box(np.array([-0.2, -0.5, 0], np.float32),
                         np.array([0.2, 0.5, 0.1], np.float32))
    rng = np.random.default_rng(1)
    stats = {"obs_mean": rng.normal(size=7), "obs_std": rng.uniform(0.2, 2, 7)} if normalized \
        else {}
    th.manual_seed(2)
    policy = build_policy(new_spec(box, act, net_arch=net_arch, use_sde=use_sde,
                                   activation=activation, log_std_init=-0.5, **stats))
    with th.no_grad():  # larger means, so that some actions are clipped
        policy.action_net.weight.mul_(20)
    numpy_policy = NumpyPolicy.of(policy)
    assert numpy_policy is not None
    obs = rng.uniform(-5, 5, (64, 7)).astype(np.float32)
    noise = np.zeros((policy.mlp_extractor.latent_dim_pi, 3) if use_sde else 3, np.float32)
    means = np.stack([numpy_policy.act(o, noise)[0] for o in obs])
    with th.no_grad():
        mode = policy.get_distribution(th.as_tensor(obs)).mode().numpy()
    predicted = policy.predict(obs, deterministic=True)[0]
    assert np.array_equal(mean_action(policy, obs), predicted)  # torch's one pass, the rollouts'
    np.testing.assert_allclose(means, mode, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.clip(means, act.low, act.high), predicted, rtol=1e-6,
                               atol=1e-6)
    assert (predicted == act.high).any() and (predicted < act.high).any()  # clipped and not


def test_a_dict_observation_flattened_acts_as_the_rollout_s_actor():
    """A goal env's dict observation goes through the NumPy pass as the rollouts' actor feeds
    torch: flattened, keys sorted (:func:`irpo_train.policy.spaces.flatten_obs`)."""
    from irpo_train.policy.spaces import flatten_obs
    from irpo_train.rollouts.rollout import PolicyActor
    from tests.cards.point_env import PointEnv

    env = PointEnv()
    flat = gym.spaces.flatten_space(env.observation_space)
    th.manual_seed(3)
    policy = build_policy(new_spec(flat, env.action_space, net_arch=[32, 32], use_sde=True))
    numpy_policy, actor = NumpyPolicy.of(policy), PolicyActor(policy, deterministic=True)
    noise = np.zeros((32, 3), np.float32)
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        mean = numpy_policy.act(flatten_obs(obs), noise)[0]
        np.testing.assert_allclose(np.clip(mean, -1, 1), actor(obs), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("change", ["GELU", "SiLU", "squashed"])
def test_a_policy_the_numpy_pass_does_not_cover_keeps_torch_s(change):
    """Activations without a NumPy form here, and a tanh-squashed gSDE policy, get no NumPy copy:
    the rollouts then step SB3's torch policy (:func:`collect_grouped` returns None)."""
    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    if change == "squashed":
        spec = new_spec(box, box, net_arch=[8], use_sde=True)
        spec["squash_output"] = True
    else:
        spec = new_spec(box, box, net_arch=[8], use_sde=False, activation=change)
    assert NumpyPolicy.of(build_policy(spec)) is None


def reach_buffer(processes: int, use_sde: bool) -> dict[str, np.ndarray]:
    env = make_training_env("reach", 4, processes, normalize_reward=True, gamma=0.98)
    try:
        config = KLPPOConfig(total_timesteps=256, value_warmup_steps=0, n_envs=4,
                             env_processes=processes, n_steps=32, batch_size=64, n_epochs=1,
                             use_sde=use_sde, update_threads=2)  # as the Reach presets
        model = make_kl_ppo(env, policy_of(env, use_sde), config)
        model.learn(256)
        buffer = model.rollout_buffer
        out = {name: getattr(buffer, name).copy() for name in
               ("observations", "actions", "rewards", "values", "log_probs", "returns")}
        out["weights"] = th.cat([p.detach().flatten() for p in model.policy.parameters()]).numpy()
        out["ret_var"] = np.asarray(env.ret_rms.var)
        return out
    finally:
        env.close()


@pytest.mark.parametrize("use_sde", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_a_grouped_run_gives_the_same_numbers_for_1_and_2_processes(use_sde):
    one, two = reach_buffer(1, use_sde), reach_buffer(2, use_sde)
    for name in one:
        assert np.array_equal(one[name], two[name]), name


def pendulum_model(grouped: bool, use_sde: bool):
    venv = VecNormalize(DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1"))] * 2),
                        norm_obs=False, norm_reward=True, gamma=0.98)
    venv.seed(3)
    config = KLPPOConfig(total_timesteps=512, value_warmup_steps=0, n_envs=2, n_steps=256,
                         batch_size=64, n_epochs=1, use_sde=use_sde, rollout_in_groups=grouped)
    model = make_kl_ppo(venv, policy_of(PENDULUM, use_sde), config)
    model.train = lambda: None  # the rollouts only
    model.learn(512)
    return model


def test_a_grouped_rollout_is_sb3s_to_float_rounding_on_a_smooth_env():
    """Pendulum's episodes end by truncation at 200 steps, inside the 256-step rollout: the
    bootstrapped reward of a truncated episode and the normaliser's statistics are checked too."""
    ours, sb3 = pendulum_model(True, True), pendulum_model(False, True)
    a, b = ours.rollout_buffer, sb3.rollout_buffer
    for name in ("observations", "actions", "rewards", "values", "log_probs", "advantages"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=2e-3, rtol=1e-3,
                                   err_msg=name)
    assert ours.num_timesteps == sb3.num_timesteps == 512
    assert float(ours.env.ret_rms.var) == pytest.approx(float(sb3.env.ret_rms.var), rel=1e-4)
    assert len(ours.ep_info_buffer) == len(sb3.ep_info_buffer) == 2  # one per env
    assert np.array_equal(ours._last_episode_starts, sb3._last_episode_starts)


def test_an_env_stack_it_does_not_cover_falls_back_to_sb3s_rollout():
    venv = VecNormalize(DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1"))]), norm_obs=True)
    assert grouped_env(venv) is None
    config = KLPPOConfig(total_timesteps=256, value_warmup_steps=0, n_steps=128, batch_size=64,
                         n_epochs=1)
    model = make_kl_ppo(venv, policy_of(PENDULUM, True), config)
    model.learn(256)
    assert model.num_timesteps == 256


def test_a_group_steps_as_dummy_vec_env_steps():
    """Episodes that terminate and that are truncated: the observations (a finished episode's
    env reset), rewards, dones and infos, with ``terminal_observation``, are DummyVecEnv's."""
    def make():
        venv = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1", max_episode_steps=15))] * 3)
        venv.seed(5)
        venv.reset()
        return venv
    ours, theirs = make(), make()
    actions = np.random.default_rng(0).integers(0, 2, size=(60, 3))
    ends = {"terminated": 0, "truncated": 0}
    for step in actions:
        rewards, dones = np.zeros(3, np.float32), np.zeros(3, bool)
        obs, infos = step_group(ours, step, rewards, dones)
        obs_b, rewards_b, dones_b, infos_b = theirs.step(step)
        assert np.array_equal(obs, obs_b) and np.array_equal(rewards, rewards_b)
        assert np.array_equal(dones, dones_b)
        for info, info_b in zip(infos, infos_b, strict=True):
            assert info.keys() == info_b.keys()
            if "terminal_observation" in info:
                assert np.array_equal(info["terminal_observation"], info_b["terminal_observation"])
                ends["truncated" if info["TimeLimit.truncated"] else "terminated"] += 1
    assert ends["terminated"] and ends["truncated"]
