"""The settings of behavioural cloning (paper Eq. 6, :mod:`irpo_train.algos.bc`):
:class:`BCConfig`, the defaults of a task the paper never tuned, and the settings of runs recorded
before a setting existed.

Torch-free, numpy-free, like :mod:`irpo_train.task.ppo_config`.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

from irpo_data.base.errors import InvalidData
from irpo_train.base.checks import check_device, check_net_arch
from irpo_train.base.settings import setting


@dataclass
class BCConfig:
    """Arguments of :func:`irpo_train.algos.bc.train_bc`. Defaults: the reach task (paper Table 7b,
    App. D)."""

    l2_weight: float = setting(1e-4, """
        Weight of the L2 penalty ½‖θ‖² (``imitation``'s convention, so Table 7's values apply).""")
    ent_weight: float = setting(1e-2, """
        Weight of the entropy bonus: the loss subtracts ``ent_weight · H[π(·|s)]``.""")
    batch_size: int = setting(256, """
        Minibatch size (state-action pairs per gradient step).""")
    epochs: int = setting(10, """
        Passes over the training split. 0 trains nothing: the policy keeps its initial weights
        (with the data's observation normaliser), a start for PPO from scratch.""")
    lr: float = setting(1e-3, """
        Adam learning rate.""")
    net_arch: list[int] = setting(factory=lambda: [256, 256], help="""
        Hidden layer sizes of the policy and value MLPs (paper: 256×256; attitude 128×128
        first).""")
    activation: str = setting("Tanh", """
        Activation of the MLPs, a ``torch.nn`` class name (paper: Tanh throughout).""")
    use_sde: bool = setting(True, """
        gSDE Gaussian as PPO uses (Table 8); must match PPO's ``use_sde`` for the weights to
        fit.""")
    normalize_obs: bool = setting(True, """
        Standardise observations with the training split's mean/std, frozen inside the policy.""")
    val_fraction: float = setting(0.1, """
        Share of state-action pairs held out to pick the best epoch; 0 keeps the last epoch.""")
    patience: int = setting(0, """
        Early stopping: stop once the validation NLL has not fallen for this many epochs (the
        policy is the best epoch's either way); 0 runs every epoch.""")
    seed: int = setting(0, """
        Seeds the split, the shuffling and the network initialisation.""")
    device: str = setting("cpu", """
        Torch device.""")
    num_threads: int = setting(1, """
        ``torch.set_num_threads`` for the run (more threads make small MLPs slower on few
        cores).""")

    def __post_init__(self) -> None:
        checks = {
            "l2_weight must be >= 0": self.l2_weight >= 0,
            "ent_weight must be >= 0": self.ent_weight >= 0,
            "batch_size must be >= 1": self.batch_size >= 1,
            "epochs must be >= 0": self.epochs >= 0,
            "patience must be >= 0": self.patience >= 0,
            "patience needs a validation split (val_fraction > 0)": (
                self.patience == 0 or self.val_fraction > 0),
            "lr must be > 0": self.lr > 0,
            "val_fraction must be in [0, 1)": 0 <= self.val_fraction < 1,
            "net_arch must be a list of positive ints": all(
                isinstance(n, numbers.Integral) and n > 0 for n in self.net_arch
            ),
            "num_threads must be >= 1": self.num_threads >= 1,
        }
        for message, ok in checks.items():
            if not ok:
                raise InvalidData(f"BCConfig: {message}")
        check_net_arch([int(n) for n in self.net_arch])
        check_device(self.device)


UNTUNED_DEFAULTS: dict[str, object] = {"use_sde": False, "epochs": 100, "patience": 10}
"""BC's settings on a task whose card has no ``[bc]`` table (a card derived from a dataset's env
spec, say), beside :class:`BCConfig`'s defaults. A plain Gaussian, not gSDE: with gSDE the
action's σ is a function of the same features as its mean, and on Pendulum-v1 demos BC lowered
the likelihood by shaping σ while the mean learnt nothing (deterministic actions uncorrelated
with the demos', return -1188 against the demos' -145); without it, 100 epochs with early
stopping (validation NLL, patience 10) clone the demos (bench/own_data_bc.py)."""


SETTINGS_BEFORE: dict[str, object] = {"patience": 0}
"""Settings added after BC policies were recorded, each at what those runs did (every epoch
run): a card without one is rebuilt with that value."""
