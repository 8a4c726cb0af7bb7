"""What env groups share wherever they step (worker processes, :mod:`irpo_train.envs.vec_env`; Ray
actors, :mod:`irpo_train.envs.ray_envs`): the layout of envs in groups, the groups' observations and
noise put together, and SB3's env queries asked of every group."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def concat_obs(parts: list) -> Any:
    """The groups' observations side by side, in env order."""
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


def env_groups(n_envs: int, groups: int) -> list[range]:
    """``n_envs`` envs split into ``groups`` contiguous ranges, ``n // groups`` (or one more)
    each: the layout of process groups and of Ray actors alike."""
    bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
    return [range(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def group_noise(noise: np.ndarray, group: range, sde: bool) -> np.ndarray:
    """A group's part of a rollout's noise: gSDE's matrices are per env, else per step and env."""
    return noise[group.start:group.stop] if sde else noise[:, group.start:group.stop]


class GroupedEnvs:
    """What a VecEnv whose envs are in groups does the same way wherever the groups are: SB3's
    env queries, each through the class's ``_ask(cmd, make, indices)`` (which asks every group
    holding one of ``indices`` with ``make(its indices)`` and answers in env order), and the
    end of a reset."""

    _ask: Callable[..., list]

    def _joined_reset(self, results: list) -> Any:
        """Every group's reset answer ``(obs, infos)``, in env order, as one reset's."""
        self.reset_infos = [info for r in results for info in r[1]]
        self._reset_seeds()  # type: ignore[attr-defined]
        self._reset_options()  # type: ignore[attr-defined]
        return concat_obs([r[0] for r in results])

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self._ask("get_attr", lambda mine: (attr_name, mine), indices)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        self._ask("set_attr", lambda mine: (attr_name, value, mine), indices)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        return self._ask("env_method",
                         lambda mine: (method_name, method_args, method_kwargs, mine), indices)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return self._ask("is_wrapped", lambda mine: (wrapper_class, mine), indices)
