"""Checks of trainer settings that the configs (:mod:`irpo_train.task`, which load without torch
or numpy) and the policy code share: layer sizes, the torch device, the executors."""

from __future__ import annotations

from typing import Any

from irpo_data.base.errors import InvalidData

MAX_PARAMETERS = 50_000_000
"""The most weights a policy may have (its MLPs, policy and value heads together): the paper's
256×256 nets have about 140k; ``net_arch [15000, 15000]`` would have 450M, minutes to build and
gigabytes to hold."""


def check_net_arch(net_arch: Any, obs_dim: int | None = None, act_dim: int | None = None) -> None:
    """Refuse hidden layer sizes that are not positive ints, or whose policy would have more
    than :data:`MAX_PARAMETERS` weights (counted for the observation and action sizes where
    given, else for the hidden layers alone), before anything is built."""
    if not isinstance(net_arch, list | tuple) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in net_arch):
        raise InvalidData(f"net_arch must be a list of positive ints, got {net_arch!r}")
    sizes = [obs_dim or 1, *net_arch]  # [] is a linear policy: the heads on the observation
    hidden = sum((a + 1) * b for a, b in zip(sizes, sizes[1:], strict=False))
    count = 2 * hidden + (sizes[-1] + 1) * ((act_dim or 1) + 1)  # policy and value MLPs, heads
    if count > MAX_PARAMETERS:
        raise InvalidData(f"net_arch {list(net_arch)} gives a policy of {count:,} weights, more "
                          f"than the {MAX_PARAMETERS:,} a policy may have; use smaller layers")


def check_device(device: Any) -> None:
    """Refuse a torch device that is not one (``bogus``) or not here (``cuda`` without CUDA),
    in one line, before a run starts or is recorded."""
    import torch as th  # here, not above: the configs that call this load without torch

    try:
        where = th.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise InvalidData(f"unknown device {str(device)[:40]!r}; use cpu, cuda or cuda:N"
                          ) from None
    if where.type == "cuda" and not th.cuda.is_available():
        raise InvalidData(f"device {device!r} needs CUDA, which this machine does not have; "
                          "use cpu")
    if where.type not in ("cpu", "cuda"):
        raise InvalidData(f"device {device!r} is not one the trainers run on; use cpu or cuda")


EXECUTORS = ("local", "ray")
"""Where rollouts and PPO's env groups run: local processes, or Ray."""
