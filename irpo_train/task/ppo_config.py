"""The settings of KL-PPO (paper Eq. 7, :mod:`irpo_train.algos.kl_ppo`): :class:`KLPPOConfig`,
its checks and the env-step arithmetic of a budget with its value warm-up.

Torch-free, numpy-free: the CLI reads each field's default and help from this class at start-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from irpo_data.base.errors import InvalidData
from irpo_train.base.checks import check_device
from irpo_train.base.settings import setting

KLSchedule = Literal["fixed", "annealed", "ema"]
KLReduction = Literal["mean", "sum"]
KL_REDUCTIONS: tuple[str, ...] = ("mean", "sum")
WarmupMode = Literal["separate", "inside"]
WARMUP_MODES: tuple[str, ...] = ("separate", "inside")
KL_SCHEDULES: tuple[str, ...] = ("fixed", "annealed", "ema")
ValueInit = Literal["fresh", "copy"]
VALUE_INITS: tuple[str, ...] = ("fresh", "copy")
LRSchedule = Literal["linear", "constant"]
LR_SCHEDULES: tuple[str, ...] = ("linear", "constant")


def check_log_std_floor(floor: float | None) -> None:
    """Refuse a floor that is not None and not finite (KLPPOConfig, KLPPO, the cycle)."""
    if floor is not None and not math.isfinite(floor):
        raise InvalidData(f"the log σ floor must be a finite number, got {floor}")


def check_update_threads(update_threads: int | None) -> None:
    """``update_threads`` must be None or a whole number ≥ 1."""
    if update_threads is not None and (isinstance(update_threads, bool)
                                       or not isinstance(update_threads, int)
                                       or update_threads < 1):
        raise InvalidData(f"update_threads must be None or a whole number >= 1, not "
                          f"{update_threads!r}")


def _check_kl_args(kl_coef: float, kl_schedule: str, ema_alpha: float, warmup: int,
                   kl_reduction: str = "mean", warmup_mode: str = "inside") -> None:
    if not math.isfinite(kl_coef) or kl_coef < 0:
        raise InvalidData(f"the KL coefficient λ must be a finite number >= 0, got {kl_coef}")
    if kl_schedule not in KL_SCHEDULES:
        raise InvalidData(f"unknown λ schedule {kl_schedule!r}; one of {', '.join(KL_SCHEDULES)}")
    if kl_reduction not in KL_REDUCTIONS:
        raise InvalidData(f"unknown KL reduction {kl_reduction!r}; one of "
                          f"{', '.join(KL_REDUCTIONS)}")
    if warmup_mode not in WARMUP_MODES:
        raise InvalidData(f"unknown warm-up mode {warmup_mode!r}; one of {', '.join(WARMUP_MODES)}")
    if not 0 <= ema_alpha <= 1:
        raise InvalidData(f"ema_alpha must be in [0, 1], got {ema_alpha}")
    if warmup < 0:
        raise InvalidData(f"value_warmup_steps must be >= 0, got {warmup}")


def warmup_timesteps(value_warmup_steps: int, rollout_steps: int) -> int:
    """Env steps a warm-up takes: ``value_warmup_steps`` rounded up to whole rollouts."""
    return -(-int(value_warmup_steps) // int(rollout_steps)) * int(rollout_steps)


def learn_timesteps(ppo_timesteps: int, value_warmup_steps: int, rollout_steps: int,
                    warmup_mode: str) -> int:
    """Env steps of ``learn()`` for a PPO budget: the budget itself (``inside``: the warm-up is
    its first part) or the warm-up plus the budget (``separate``).

    An ``inside`` budget that the warm-up fills is refused: it would train nothing."""
    warmup = warmup_timesteps(value_warmup_steps, rollout_steps)
    if warmup_mode == "separate":
        return warmup + int(ppo_timesteps)
    if value_warmup_steps and ppo_timesteps <= warmup:
        raise InvalidData(
            f"a PPO budget of {ppo_timesteps} env steps is all value warm-up ({warmup} steps, "
            f"inside the budget): raise the steps or lower the warm-up")
    return int(ppo_timesteps)


SETTINGS_BEFORE: dict[str, Any] = {"failure_penalty": None, "update_threads": None,
                                   "fused_adam": False}
"""Settings added after runs were recorded and checkpointed, each at what those runs did (no
failure penalty, the update on the run's threads, SB3's Adam). A card without one is rebuilt
with that value, not the preset's; a checkpoint's key holds one only at another value, so that
those runs still resume."""


def check_fused_adam(fused_adam: bool) -> None:
    """``fused_adam`` must be True or False (not 1, not "true")."""
    if not isinstance(fused_adam, bool):
        raise InvalidData(f"fused_adam must be true or false, not {fused_adam!r}")


MAX_ENVS = 256
"""The most parallel environments a PPO run may make (``n_envs``, ``--envs``; the authors' runs
use 8): each holds its own simulator, and a hundred thousand of them fill memory before the
first step."""


@dataclass
class KLPPOConfig:
    """Arguments of :func:`irpo_train.algos.kl_ppo.make_kl_ppo`. The task cards' presets
    (``[ppo.paper]``, ``[ppo.authors]``) fill them in; the defaults here are SB3's and the paper's
    Table 8."""

    kl_coef: float = setting(0.1, """
        λ, the weight of KL(π_ref ‖ π) in the loss; its unit is set by ``kl_reduction``.""")
    kl_reduction: KLReduction = setting("mean", """
        How the KL of the d action dimensions is reduced per state: ``mean`` (the authors' code:
        SB3's per-dimension KL averaged, so λ weighs nats per dimension) or ``sum`` (the joint
        KL, d times larger: ``sum`` with λ/d is ``mean`` with λ).""")
    kl_schedule: KLSchedule = setting("fixed", """
        ``fixed`` (IRPO, and baseline 1), ``annealed`` (λ → 0 linearly) or ``ema`` (moving
        π_ref).""")
    ema_alpha: float = setting(0.99, """
        α of ``ema``: π_ref ← α·π_ref + (1 − α)·π after every PPO iteration.""")
    total_timesteps: int = setting(1_250_000, """
        PPO's budget in env steps (Table 8: train_steps); includes the warm-up only when
        ``warmup_mode`` is ``inside``.""")
    value_warmup_steps: int = setting(25_600, """
        Env steps of value warm-up (rounded up to whole rollouts).""")
    warmup_mode: WarmupMode = setting("inside", """
        ``separate``: a phase of its own before the budget, its own lr schedule, the actor's
        layers frozen, V(s) and log σ trained under the full loss (the authors'). ``inside``:
        the first steps of the budget, V(s) alone.""")
    learning_rate: float = setting(1e-4, """
        Adam learning rate of policy and value (Table 8: lr).""")
    lr_schedule: LRSchedule = setting("linear", """
        ``linear``: from ``learning_rate`` to 0 over each phase (the authors' code wraps the lr
        in a linear schedule); ``constant``: ``learning_rate`` throughout.""")
    n_envs: int = setting(1, """
        Parallel environments; a rollout is ``n_steps`` × ``n_envs`` steps. At most 256
        (:data:`MAX_ENVS`: each holds its own simulator).""")
    env_processes: int = setting(1, """
        Processes that step the ``n_envs`` environments (1: all in this process).""")
    normalize_reward: bool = setting(False, """
        Scale rewards by a running std of the discounted return (SB3 ``VecNormalize`` with
        ``norm_obs=False``); its statistics are saved with the policy.""")
    n_steps: int = setting(256, """
        Steps per environment per rollout.""")
    batch_size: int = setting(64, """
        PPO minibatch size.""")
    n_epochs: int = setting(5, """
        Passes over each rollout.""")
    gamma: float = setting(0.98, """
        Discount factor γ.""")
    gae_lambda: float = setting(0.92, """
        GAE λ (not the KL λ).""")
    ent_coef: float = setting(1e-4, """
        Entropy bonus coefficient.""")
    value_init: ValueInit = setting("fresh", """
        ``fresh``: V(s) starts from SB3's initialisation; ``copy``: from the BC policy's value
        head, which BC's L2 term leaves at ~0, a dead critic (:class:`KLPPO`).""")
    train_max_episode_steps: int | None = setting(None, """
        None: training episodes end where the task's do (its ``max_episode_steps``). A number:
        training episodes are truncated there instead (the authors' Reach RL script: 100, with
        BC and evaluation at 50); evaluations and selection keep the task's limit.""")
    failure_penalty: float | None = setting(None, """
        None: a training episode that ends without success (a crash) ends with its step reward.
        A negative number r: it is also charged r for every step left to the episode limit,
        discounted by ``gamma`` (:class:`irpo_train.envs.vec_env.FailurePenalty`), so that
        crashing early never beats flying on; the authors' attitude env does this with r = −1,
        its worst step reward. Evaluations and selection keep the task's reward.""")
    log_std_floor: float | None = setting(None, """
        None: π starts with the BC policy's σ (the paper). A number: PPO first raises π's log σ
        parameters so their median is at least this (:func:`raise_log_std`); π_ref keeps BC's σ.""")
    clip_range: float = setting(0.2, """
        PPO ratio clipping (SB3 default).""")
    vf_coef: float = setting(0.5, """
        Value loss coefficient (SB3 default).""")
    max_grad_norm: float = setting(0.5, """
        Gradient norm clip (SB3 default).""")
    use_sde: bool = setting(True, """
        gSDE exploration; must equal the BC policy's ``use_sde``.""")
    normalize_advantage: bool = setting(True, """
        Normalise advantages per minibatch.""")
    checkpoint_every: int = setting(50_000, """
        Env steps between checkpoints of a run that has a checkpoint folder (0: none). At each,
        every env starts a new episode from seeds derived from ``seed``, so a resumed run
        continues exactly as the uninterrupted one.""")
    seed: int | None = setting(0, """
        Seeds SB3 (environment, torch, numpy).""")
    device: str = setting("cpu", """
        Torch device.""")
    num_threads: int = setting(1, """
        ``torch.set_num_threads`` for the run (two threads make SB3 10–15× slower on 2 cores).""")
    rollout_in_groups: bool = setting(True, """
        Collect each rollout where the envs step, with a NumPy copy of the policy, one message
        per process and rollout (:mod:`irpo_train.policy.grouped_rollout`). False: SB3's
        rollout, which waits for the main process at every env step.""")
    update_threads: int | None = setting(None, """
        torch's threads in PPO's update, while the env processes wait for the next rollout
        (None: ``num_threads``). On 2 cores, 2 take about a quarter off the update of Reach's
        256×256 policy. Like ``num_threads``, part of the recipe: another count gives other
        weights.""")
    fused_adam: bool = setting(True, """
        Step the policy with torch's fused Adam (:data:`ADAM_KWARGS`): on Reach's policy the
        update takes about a fifth less time. False: SB3's Adam, a loop over the parameters, as
        every run before this setting (their cards lack it, and rebuild with False). Part of the
        recipe: the two round differently.""")
    verbose: int = setting(0, """
        SB3 verbosity.""")
    preset: str | None = setting(None, """
        The task card's preset these values came from (recorded on the card).""")

    def __post_init__(self) -> None:
        _check_kl_args(self.kl_coef, self.kl_schedule, self.ema_alpha, self.value_warmup_steps,
                       self.kl_reduction, self.warmup_mode)
        check_log_std_floor(self.log_std_floor)
        check_update_threads(self.update_threads)
        check_fused_adam(self.fused_adam)
        check_device(self.device)
        checks = {
            f"n_envs must be between 1 and {MAX_ENVS}, got {self.n_envs}":
                1 <= self.n_envs <= MAX_ENVS,
            "env_processes must be between 1 and n_envs": 1 <= self.env_processes <= self.n_envs,
            "checkpoint_every must be >= 0": self.checkpoint_every >= 0,
            "total_timesteps must be >= 1": self.total_timesteps >= 1,
            "learning_rate must be > 0": self.learning_rate > 0,
            f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}":
                self.lr_schedule in LR_SCHEDULES,
            "n_steps must be >= 2": self.n_steps >= 2,
            "batch_size must be >= 2": self.batch_size >= 2,
            f"batch_size ({self.batch_size}) must not exceed a rollout (n_steps {self.n_steps} × "
            f"n_envs {self.n_envs} = {self.n_steps * self.n_envs}): every epoch would train on "
            "one truncated minibatch": self.batch_size <= self.n_steps * self.n_envs,
            "n_epochs must be >= 1": self.n_epochs >= 1,
            "gamma must be in (0, 1]": 0 < self.gamma <= 1,
            "gae_lambda must be in [0, 1]": 0 <= self.gae_lambda <= 1,
            "clip_range must be > 0": self.clip_range > 0,
            "num_threads must be >= 1": self.num_threads >= 1,
            f"value_init must be one of {', '.join(VALUE_INITS)}":
                self.value_init in VALUE_INITS,
            "failure_penalty must be None or a finite negative number (a cost per step left; "
            "0 would charge nothing and a positive one would reward a crash)":
                self.failure_penalty is None or (
                    isinstance(self.failure_penalty, int | float)
                    and not isinstance(self.failure_penalty, bool)
                    and math.isfinite(self.failure_penalty) and self.failure_penalty < 0),
            "train_max_episode_steps must be None or >= 1":
                self.train_max_episode_steps is None or self.train_max_episode_steps >= 1,
        }
        for message, ok in checks.items():
            if not ok:
                raise InvalidData(f"KLPPOConfig: {message}")
        learn_timesteps(self.total_timesteps, self.value_warmup_steps,
                        self.n_steps * self.n_envs, self.warmup_mode)
