"""KL-PPO (Eq. 7): the KL term, its strength, the value warm-up, the λ schedules, the checks."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from irpo_data.base.errors import InvalidData
from irpo_train.algos.kl_ppo import (
    KLPPO,
    KLPPOConfig,
    gaussian_kl,
    kl_to_reference,
    make_kl_ppo,
    quiet_logger,
    raise_log_std,
    train_kl_ppo,
)
from irpo_train.policy.policy_io import build_policy, new_spec

PENDULUM = gym.make("Pendulum-v1")


def pendulum_policy(use_sde: bool = True, seed: int = 0, net_arch=(32, 32), **spec_kwargs):
    th.manual_seed(seed)
    spec = new_spec(
        PENDULUM.observation_space,
        PENDULUM.action_space,
        net_arch=list(net_arch),
        use_sde=use_sde,
        **spec_kwargs,
    )
    return build_policy(spec)


def quiet(model: KLPPO) -> KLPPO:
    model.set_logger(quiet_logger())
    return model


def small_config(**overrides) -> KLPPOConfig:
    base = dict(value_warmup_steps=0, total_timesteps=512, n_steps=256, batch_size=64)
    return KLPPOConfig(**{**base, **overrides})


def rollout_obs(model: KLPPO) -> th.Tensor:
    buffer = model.rollout_buffer
    return th.as_tensor(buffer.observations.reshape(-1, *model.observation_space.shape))


# --------------------------------------------------------------------------- the KL term


def test_gaussian_kl_matches_torch():
    g = th.Generator().manual_seed(0)
    p = th.distributions.Normal(th.randn(7, 3, generator=g), th.rand(7, 3, generator=g) + 0.1)
    q = th.distributions.Normal(th.randn(7, 3, generator=g), th.rand(7, 3, generator=g) + 0.1)
    expected = th.distributions.kl_divergence(p, q).sum(-1)
    assert th.allclose(gaussian_kl(p, q), expected, atol=1e-5)


@pytest.mark.parametrize("use_sde", [False, True])
def test_kl_is_zero_for_identical_policies(use_sde):
    model = quiet(make_kl_ppo(PENDULUM, pendulum_policy(use_sde), small_config(use_sde=use_sde)))
    obs = th.as_tensor(np.stack([PENDULUM.observation_space.sample() for _ in range(32)]))
    kl = kl_to_reference(model.ref_policy, obs, model.policy.get_distribution(obs))
    assert kl.shape == (32,)
    assert th.all(kl.abs() < 1e-6)


@pytest.mark.parametrize("use_sde", [False, True])
def test_kl_matches_a_monte_carlo_estimate(use_sde):
    ref = pendulum_policy(use_sde, seed=1, log_std_init=-0.5)
    pi = pendulum_policy(use_sde, seed=2, log_std_init=-1.0)
    obs = th.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -2.0], [-0.6, 0.8, 4.0]])
    with th.no_grad():
        analytic = kl_to_reference(ref, obs, pi.get_distribution(obs))
        # E_{a ~ π_ref}[log π_ref(a|s) − log π(a|s)], 200k samples per state
        ref_normal = ref.get_distribution(obs).distribution
        pi_normal = pi.get_distribution(obs).distribution
        a = ref_normal.sample((200_000,))
        estimate = (ref_normal.log_prob(a) - pi_normal.log_prob(a)).sum(-1).mean(0)
    assert th.all(analytic > 0.05)
    assert th.allclose(analytic, estimate, rtol=0.03, atol=0.01)


def test_kl_gradient_reaches_the_policy_only():
    model = quiet(make_kl_ppo(PENDULUM, pendulum_policy(), small_config()))
    with th.no_grad():
        model.policy.action_net.bias.add_(0.3)
    obs = th.as_tensor(np.stack([PENDULUM.observation_space.sample() for _ in range(8)]))
    kl = kl_to_reference(model.ref_policy, obs, model.policy.get_distribution(obs)).mean()
    kl.backward()
    assert model.policy.action_net.bias.grad.abs().sum() > 0
    assert all(p.grad is None and not p.requires_grad for p in model.ref_policy.parameters())


# --------------------------------------------------------------------------- training


@pytest.mark.parametrize("use_sde", [False, True])
def test_large_lambda_keeps_the_policy_at_the_reference(use_sde):
    kls = {}
    for lam in (0.0, 1e3):
        config = small_config(
            kl_coef=lam, use_sde=use_sde, learning_rate=1e-3, total_timesteps=1024
        )
        model = quiet(make_kl_ppo(PENDULUM, pendulum_policy(use_sde), config))
        model.learn(config.total_timesteps)
        obs = rollout_obs(model)
        with th.no_grad():
            dist = model.policy.get_distribution(obs)
            kls[lam] = kl_to_reference(model.ref_policy, obs, dist).mean().item()
    assert kls[1e3] < 1e-5
    assert kls[1e3] < kls[0.0] / 100


def test_value_warmup_trains_the_value_and_freezes_the_policy():
    init = pendulum_policy()
    config = small_config(value_warmup_steps=512, total_timesteps=768,
                          lr_schedule="constant")  # linear: 0 at the end
    model = quiet(make_kl_ppo(PENDULUM, init, config))
    model.learn(512)
    assert model.warmup_steps_done == 512
    before, after = init.state_dict(), model.policy.state_dict()
    actor = [k for k in before if not k.startswith(("value_net", "mlp_extractor.value_net"))]
    critic = [k for k in before if k not in actor]
    assert all(th.equal(before[k], after[k]) for k in actor)
    assert any(not th.equal(before[k], after[k]) for k in critic)
    assert "train/value_warmup_loss" in model.logger.name_to_value

    model.learn(256, reset_num_timesteps=False)  # warm-up is over: PPO moves the policy now
    assert "train/kl_to_ref" in model.logger.name_to_value
    assert not th.equal(before["action_net.weight"], model.policy.state_dict()["action_net.weight"])


@pytest.mark.parametrize("schedule", ["fixed", "annealed", "ema"])
def test_schedules_smoke(schedule):
    init = pendulum_policy()
    config = small_config(
        kl_schedule=schedule,
        value_warmup_steps=256,
        total_timesteps=768,
        learning_rate=1e-3,
        ema_alpha=0.5,
    )
    model = quiet(make_kl_ppo(PENDULUM, init, config))
    coefs = []
    original_train = model.train

    def train_and_record():
        original_train()
        coefs.append(model.logger.name_to_value.get("train/kl_coef"))

    model.train = train_and_record
    model.learn(config.total_timesteps)

    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/kl_to_ref"]) and logged["train/kl_to_ref"] >= 0
    ppo_coefs = [c for c in coefs if c is not None]
    assert len(ppo_coefs) == 2
    ref_moved = not th.equal(init.action_net.weight, model.ref_policy.action_net.weight)
    if schedule == "annealed":
        assert ppo_coefs[0] > ppo_coefs[1] and ppo_coefs[0] < 0.1
    else:
        assert ppo_coefs == [0.1, 0.1]
    assert ref_moved == (schedule == "ema")
    curve = model.kl_history  # one JSON-plain point per iteration, for the policy card
    assert [p["phase"] for p in curve] == ["value_warmup", "ppo", "ppo"]
    assert [p["timesteps"] for p in curve] == [256, 512, 768]
    assert [p["kl_coef"] for p in curve[1:]] == ppo_coefs
    json.dumps(curve, allow_nan=False)


def test_update_threads_hold_for_the_update_alone():
    model = make_kl_ppo(PENDULUM, pendulum_policy(), small_config(update_threads=2))
    inner, seen = model._train_ppo, []

    def train_ppo(phase):
        seen.append(th.get_num_threads())
        inner(phase)

    model._train_ppo = train_ppo
    model.learn(512)
    assert seen == [2, 2]
    assert th.get_num_threads() == 1  # the run's num_threads, in its rollouts


def test_train_kl_ppo_runs_a_whole_config():
    model = train_kl_ppo(PENDULUM, pendulum_policy(), small_config(total_timesteps=256))
    assert model.num_timesteps == 256


def test_sb3_save_and_load_keep_the_reference(tmp_path):
    init = pendulum_policy()
    model = quiet(
        make_kl_ppo(
            PENDULUM, init, small_config(kl_schedule="ema", ema_alpha=0.5, learning_rate=1e-3)
        )
    )
    model.learn(512)
    model.save(tmp_path / "model.zip")
    loaded = KLPPO.load(tmp_path / "model.zip", env=PENDULUM)
    assert loaded.kl_schedule == "ema" and loaded.ema_alpha == 0.5
    for a, b in zip(model.ref_policy.parameters(), loaded.ref_policy.parameters(), strict=True):
        assert th.equal(a, b)
    assert not any(p.requires_grad for p in loaded.ref_policy.parameters())


class DictGoalEnv(gym.Env):
    """A one-step dict-observation env: enough to check the flattening in ``make_kl_ppo``."""

    def __init__(self):
        box = spaces.Box(-1, 1, (2,), np.float32)
        self.observation_space = spaces.Dict(
            {"observation": box, "achieved_goal": box, "desired_goal": box}
        )
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


def test_dict_observation_env_is_flattened():
    flat = spaces.flatten_space(DictGoalEnv().observation_space)
    th.manual_seed(0)
    init = build_policy(new_spec(flat, DictGoalEnv().action_space, net_arch=[8], use_sde=True))
    model = quiet(make_kl_ppo(DictGoalEnv(), init, small_config(total_timesteps=128, n_steps=128)))
    model.learn(128)
    assert model.observation_space.shape == (6,)


# --------------------------------------------------------------------------- user errors


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"kl_coef": -0.1}, "λ"),
        ({"kl_coef": float("nan")}, "λ"),
        ({"kl_schedule": "cosine"}, "schedule"),
        ({"ema_alpha": 1.5}, "ema_alpha"),
        ({"value_warmup_steps": -1}, "value_warmup_steps"),
        ({"batch_size": 1}, "batch_size"),
        ({"update_threads": 0}, "update_threads"),
        ({"update_threads": True}, "update_threads"),
        ({"update_threads": "2"}, "update_threads"),
    ],
)
def test_bad_config_raises_invalid_data(kwargs, message):
    with pytest.raises(InvalidData, match=message):
        KLPPOConfig(**kwargs)


def test_negative_lambda_is_refused_by_the_class_too():
    with pytest.raises(InvalidData, match="λ"):
        KLPPO("MlpPolicy", PENDULUM, kl_coef=-1.0)


def test_use_sde_mismatch_is_refused():
    with pytest.raises(InvalidData, match="use_sde"):
        make_kl_ppo(PENDULUM, pendulum_policy(use_sde=False), small_config(use_sde=True))


def test_policy_for_another_observation_shape_is_refused():
    other = build_policy(
        new_spec(
            spaces.Box(-1, 1, (5,), np.float32), PENDULUM.action_space, net_arch=[8], use_sde=True
        )
    )
    with pytest.raises(InvalidData, match="shape"):
        make_kl_ppo(PENDULUM, other, small_config())


@pytest.mark.slow
def test_stronger_lambda_stays_closer_over_a_longer_run():
    """Over 8k steps, the final KL to π_ref falls as λ grows (0 > 0.1 > 10)."""
    kls = []
    for lam in (0.0, 0.1, 10.0):
        config = small_config(kl_coef=lam, learning_rate=1e-3, total_timesteps=8192)
        model = quiet(make_kl_ppo(PENDULUM, pendulum_policy(), config))
        model.learn(config.total_timesteps)
        obs = rollout_obs(model)
        with th.no_grad():
            dist = model.policy.get_distribution(obs)
            kls.append(kl_to_reference(model.ref_policy, obs, dist).mean().item())
    assert kls[0] > kls[1] > kls[2]


@pytest.mark.parametrize("schedule, at_quarter", [("linear", 2.5e-5), ("constant", 1e-4)])
def test_learning_rate_schedule(schedule, at_quarter):
    """``linear`` decays Table 8's lr to 0 over the run (SB3 passes the progress remaining)."""
    model = make_kl_ppo(PENDULUM, pendulum_policy(), small_config(lr_schedule=schedule))
    assert model.lr_schedule(1.0) == pytest.approx(1e-4)
    assert model.lr_schedule(0.25) == pytest.approx(at_quarter)


def test_unknown_learning_rate_schedule_is_refused():
    with pytest.raises(InvalidData, match="lr_schedule must be one of linear, constant"):
        small_config(lr_schedule="cosine")


# --------------------------------------------------------------------------- the log σ floor

POLICY = pendulum_policy()


@settings(max_examples=40, deadline=None)
@given(floor=st.floats(-6.0, 2.0), offset=st.floats(-3.0, 3.0))
def test_raise_log_std_is_the_least_uniform_shift_to_the_floor(floor, offset):
    """shift = max(0, floor − median log σ): after it the median is ≥ floor, every parameter
    moved by the same shift, and a policy already at the floor is left as it was."""
    with th.no_grad():
        POLICY.log_std.copy_(th.linspace(-1, 1, POLICY.log_std.numel()).view_as(POLICY.log_std)
                             + offset)
    before = POLICY.log_std.detach().clone()
    shift = raise_log_std(POLICY, floor)
    after = POLICY.log_std.detach()
    assert shift == pytest.approx(max(0.0, floor - float(before.median())))
    assert th.allclose(after - before, th.full_like(before, shift), atol=1e-5)
    assert float(after.median()) >= floor - 1e-5
    if float(before.median()) >= floor:
        assert shift == 0.0 and th.equal(after, before)


def test_log_std_floor_raises_pi_and_leaves_the_reference():
    init = pendulum_policy()
    with th.no_grad():
        init.log_std.fill_(-4.0)
    model = make_kl_ppo(PENDULUM, init, small_config(log_std_floor=-3.0))
    assert model.log_std_shift == pytest.approx(1.0)
    assert th.allclose(model.policy.log_std, th.full_like(init.log_std, -3.0))
    assert th.equal(model.ref_policy.log_std, init.log_std)
    obs = th.as_tensor(PENDULUM.observation_space.sample()[None])
    with th.no_grad():  # same mean, so the KL comes from σ alone, and it is > 0
        kl = kl_to_reference(model.ref_policy, obs, model.policy.get_distribution(obs))
    assert kl.item() > 0


def test_without_a_floor_pi_starts_with_the_bc_sigma():
    init = pendulum_policy()
    model = make_kl_ppo(PENDULUM, init, small_config())
    assert model.log_std_shift == 0.0
    assert th.equal(model.policy.log_std, init.log_std)


def test_a_non_finite_floor_is_refused():
    with pytest.raises(InvalidData, match="log σ floor"):
        small_config(log_std_floor=float("nan"))


# --------------------------------------------------------------------------- KL units, SB3 parity


def test_mean_reduction_is_the_sum_over_the_action_dimensions():
    g = th.Generator().manual_seed(3)
    p = th.distributions.Normal(th.randn(9, 4, generator=g), th.rand(9, 4, generator=g) + 0.05)
    q = th.distributions.Normal(th.randn(9, 4, generator=g), th.rand(9, 4, generator=g) + 0.05)
    summed, mean = gaussian_kl(p, q, "sum"), gaussian_kl(p, q, "mean")
    assert th.allclose(mean, summed / 4, rtol=1e-6)
    assert th.allclose(mean, th.distributions.kl_divergence(p, q).mean(-1), atol=1e-5)


def test_the_config_defaults_to_the_authors_mean_reduction():
    assert KLPPOConfig().kl_reduction == "mean"
    with pytest.raises(InvalidData, match="KL reduction"):
        KLPPOConfig(kl_reduction="max")


@pytest.mark.parametrize("use_sde", [False, True])
def test_lambda_zero_is_sb3_ppo_bit_for_bit(use_sde):
    from stable_baselines3 import PPO

    from irpo_train.algos.kl_ppo import ppo_kwargs, with_fused_adam
    from irpo_train.policy.policy_io import policy_kwargs, policy_spec

    init = pendulum_policy(use_sde)
    # V(s) copied, a constant lr and SB3's rollout loop: the three places where KLPPO departs
    # from SB3 on purpose (a fresh V(s); the linear schedule read at each rollout's start;
    # rollouts collected in groups with a NumPy policy) are set to SB3's way; the fourth,
    # torch's fused Adam, is given to SB3's PPO
    config = small_config(kl_coef=0.0, use_sde=use_sde, total_timesteps=768, learning_rate=1e-3,
                          value_init="copy", lr_schedule="constant", rollout_in_groups=False)
    ours = quiet(make_kl_ppo(gym.make("Pendulum-v1"), init, config))
    ours.learn(config.total_timesteps)
    theirs = PPO("MlpPolicy", gym.make("Pendulum-v1"),
                 policy_kwargs=with_fused_adam(policy_kwargs(policy_spec(init))),
                 **ppo_kwargs(config))
    theirs.set_logger(quiet_logger())
    theirs.policy.load_state_dict(init.state_dict())
    theirs.learn(config.total_timesteps)
    a, b = ours.policy.state_dict(), theirs.policy.state_dict()
    assert a.keys() == b.keys()
    assert all(th.equal(a[k], b[k]) for k in a)
    assert not th.equal(a["action_net.weight"], init.state_dict()["action_net.weight"])


def test_the_policy_steps_with_fused_adam_at_sb3s_eps_unless_told_otherwise():
    from irpo_train.algos.kl_ppo import with_fused_adam

    model = make_kl_ppo(PENDULUM, pendulum_policy(), small_config())
    group = model.policy.optimizer.param_groups[0]
    assert type(model.policy.optimizer) is th.optim.Adam
    assert group["fused"] is True and group["eps"] == 1e-5
    own = {"optimizer_kwargs": {"eps": 1e-3}}
    assert with_fused_adam(own) == own
    rmsprop = {"optimizer_class": th.optim.RMSprop}
    assert with_fused_adam(rmsprop) == rmsprop
    plain = make_kl_ppo(PENDULUM, pendulum_policy(), small_config(fused_adam=False))
    assert not plain.policy.optimizer.param_groups[0]["fused"]
    assert plain.policy.optimizer.param_groups[0]["eps"] == 1e-5


# --------------------------------------------------------------------------- the warm-up


def test_a_budget_that_is_all_inside_warmup_is_refused():
    with pytest.raises(InvalidData, match="all value warm-up"):
        KLPPOConfig(total_timesteps=20_000, value_warmup_steps=25_600)
    with pytest.raises(InvalidData, match="all value warm-up"):  # rounded up to whole rollouts
        KLPPOConfig(total_timesteps=512, value_warmup_steps=300, n_steps=256)
    # a separate warm-up comes on top of the budget, so any budget trains
    assert KLPPOConfig(total_timesteps=512, value_warmup_steps=25_600, warmup_mode="separate")


def test_separate_warmup_trains_value_and_log_std_and_keeps_the_mean():
    init = pendulum_policy(use_sde=True)
    config = small_config(value_warmup_steps=512, warmup_mode="separate", total_timesteps=512,
                          learning_rate=1e-3)
    model = quiet(make_kl_ppo(PENDULUM, init, config))
    assert model.learn_timesteps(512) == 1024
    model.learn(512)  # the warm-up alone
    before, after = init.state_dict(), model.policy.state_dict()
    actor = [k for k in before if k.startswith(("mlp_extractor.policy_net", "action_net"))]
    assert actor and all(th.equal(before[k], after[k]) for k in actor)
    assert not th.equal(before["log_std"], after["log_std"])
    assert not th.equal(before["value_net.weight"], after["value_net.weight"])
    assert [p["phase"] for p in model.kl_history] == ["value_warmup", "value_warmup"]
    assert all(p.requires_grad for p in model.policy.parameters())


def test_separate_warmup_has_its_own_lr_schedule():
    config = small_config(value_warmup_steps=512, warmup_mode="separate", total_timesteps=1024,
                          learning_rate=1e-3)
    model = quiet(make_kl_ppo(PENDULUM, pendulum_policy(), config))
    rates = []
    original = model.train

    def train_and_record():
        original()  # sets the lr of this update, then steps with it
        rates.append(model.policy.optimizer.param_groups[0]["lr"])

    model.train = train_and_record
    model.learn(model.learn_timesteps(config.total_timesteps))
    # warm-up: 2 rollouts over 512 steps (lr 1e-3·(1 − t/512), t at each rollout's start);
    # PPO: 4 over 1024 steps; no update at lr 0
    assert rates == pytest.approx([1e-3, 5e-4, 1e-3, 7.5e-4, 5e-4, 2.5e-4])


def test_value_function_starts_fresh_unless_copied_from_the_bc_head():
    """BC's L2 term leaves the never-trained value head at ~0 (a constant critic); PPO starts
    V(s) from SB3's initialisation by default, and copies the head only when told."""
    import gymnasium as gym
    import numpy as np

    from irpo_train.algos.bc import train_bc
    from irpo_train.algos.kl_ppo import is_value_param, make_kl_ppo
    from irpo_train.task.bc_config import BCConfig
    from irpo_train.task.ppo_config import KLPPOConfig

    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4096, 3)).astype(np.float32)
    bc, _ = train_bc(obs, np.clip(obs[:, :1], -2, 2), env.observation_space, env.action_space,
                     BCConfig(epochs=10, batch_size=64, lr=1e-2, net_arch=[16, 16],
                              use_sde=False))
    head = {k: v for k, v in bc.state_dict().items() if is_value_param(k) and k.endswith("weight")}
    assert max(float(v.abs().max()) for v in head.values()) < 1e-6  # dead after BC
    fresh = make_kl_ppo(env, bc, KLPPOConfig(use_sde=False, n_steps=64, batch_size=32))
    copied = make_kl_ppo(env, bc, KLPPOConfig(use_sde=False, n_steps=64, batch_size=32,
                                              value_init="copy"))
    for name, value in fresh.policy.state_dict().items():
        same = bool((value == bc.state_dict()[name]).all())
        assert same != is_value_param(name) or not name.endswith("weight"), name
        assert bool((copied.policy.state_dict()[name] == bc.state_dict()[name]).all()), name
    env.close()


def test_training_episodes_can_be_longer_than_the_task_s():
    from irpo_train.envs.vec_env import make_training_env

    venv = make_training_env("reach", 1, max_episode_steps=100)
    assert venv.envs[0].spec.max_episode_steps == 100  # the Monitor's env spec
    venv.close()
    with pytest.raises(InvalidData, match="train_max_episode_steps"):
        KLPPOConfig(train_max_episode_steps=0)


def test_a_one_update_budget_moves_the_actor_with_a_linear_lr():
    """The linear schedule is read at each rollout's start: no update runs at lr 0."""
    env = gym.make("Pendulum-v1")
    config = KLPPOConfig(use_sde=False, n_steps=64, batch_size=32, total_timesteps=64,
                         value_warmup_steps=64, warmup_mode="separate", lr_schedule="linear")
    model = make_kl_ppo(env, build_policy(new_spec(env.observation_space, env.action_space,
                                                   net_arch=[8, 8], use_sde=False)), config)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(model.learn_timesteps(config.total_timesteps))
    after = model.policy.state_dict()
    assert any(not th.equal(before[k], after[k]) for k in after if k.startswith("action_net"))
    assert [p["phase"] for p in model.kl_history] == ["value_warmup", "ppo"]
    assert model.kl_history[-1]["approx_kl"] > 0
    env.close()


def test_a_minibatch_larger_than_the_rollout_is_refused_naming_both():
    with pytest.raises(InvalidData, match=r"batch_size \(4096\) must not exceed a rollout "
                       r"\(n_steps 2048 × n_envs 1 = 2048\)"):
        KLPPOConfig(batch_size=4096, n_steps=2048, n_envs=1)


def test_every_card_preset_holds_a_minibatch_per_rollout():
    from irpo_data.task.card import list_tasks
    from irpo_train.loop.train import ppo_config, ppo_presets

    for task in list_tasks():
        for preset in ppo_presets(task):
            config = ppo_config(task, preset)
            assert config.batch_size <= config.n_steps * config.n_envs, (task, preset)


def test_training_writes_nothing_into_the_temp_directory(tmp_path, monkeypatch):
    import tempfile

    from stable_baselines3.common.logger import configure

    def sb3_folders() -> list:
        return sorted(tmp_path.glob("SB3-*"))

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    configure(None, [])  # SB3's default logger, for contrast: an empty SB3-<time> folder
    assert len(sb3_folders()) == 1
    sb3_folders()[0].rmdir()
    config = small_config(total_timesteps=256)
    make_kl_ppo(gym.make("Pendulum-v1"), pendulum_policy(), config).learn(256)
    assert sb3_folders() == []


@pytest.mark.parametrize("bad", [1, 0, "true", None])
def test_fused_adam_must_be_true_or_false(bad):
    with pytest.raises(InvalidData, match="fused_adam must be true or false"):
        KLPPOConfig(fused_adam=bad)
    with pytest.raises(InvalidData, match="fused_adam must be true or false"):
        KLPPO("MlpPolicy", PENDULUM, fused_adam=bad)
