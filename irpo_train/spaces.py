"""The one observation layout policies see: a dict observation flattened in sorted key order.

The tasks return dict observations (``achieved_goal``, ``desired_goal``, ``observation``). Every
policy in the project — BC on stored steps, PPO on a live environment, evaluation — sees the
vector that :class:`gymnasium.wrappers.FlattenObservation` produces for a
:class:`gymnasium.spaces.Dict` built from a plain ``dict``: the keys in **sorted** order, each entry
flattened, concatenated::

    [ achieved_goal | desired_goal | observation ]

:func:`flatten_obs` does the same for a whole batch of stored steps at once (one 2-D array per key),
so a BC policy trained on the store and a PPO policy trained behind ``FlattenObservation`` read the
same numbers in the same places.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

from irpo_data.base.errors import InvalidData


def flatten_obs(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """Concatenate a dict observation in sorted key order, as ``gymnasium.spaces.flatten`` does.

    ``obs[key]`` is either one observation (1-D, shape ``(d_key,)``) or a batch (shape
    ``(N, d_key, ...)``, trailing dimensions flattened). The result is float32, shape
    ``(sum d_key,)`` or ``(N, sum d_key)``. All entries must agree on being batched and on ``N``.
    """
    if not obs:
        raise InvalidData("flatten_obs: the observation dict is empty")
    keys = sorted(obs)
    arrays = [np.asarray(obs[k]) for k in keys]
    if all(a.ndim == 1 for a in arrays):
        return np.concatenate(arrays).astype(np.float32, copy=False)
    if any(a.ndim < 2 for a in arrays):
        shapes = {k: a.shape for k, a in zip(keys, arrays, strict=True)}
        raise InvalidData(f"flatten_obs: mix of single and batched entries {shapes}")
    n = arrays[0].shape[0]
    if any(a.shape[0] != n for a in arrays):
        lengths = {k: a.shape[0] for k, a in zip(keys, arrays, strict=True)}
        raise InvalidData(f"flatten_obs: entries have different lengths {lengths}")
    flat = [a.reshape(n, -1) for a in arrays]
    return np.concatenate(flat, axis=1).astype(np.float32, copy=False)


def check_sorted(space: spaces.Space) -> None:
    """Refuse a :class:`~gymnasium.spaces.Dict` whose keys are not sorted.

    ``FlattenObservation`` follows the space's key order; only a sorted order agrees with
    :func:`flatten_obs` (a ``Dict`` built from a plain ``dict`` is sorted; one built from an
    ``OrderedDict`` keeps its order).
    """
    if isinstance(space, spaces.Dict):
        keys = list(space.spaces)
        if keys != sorted(keys):
            raise InvalidData(
                f"dict observation keys {keys} are not sorted; build the Dict space from a plain "
                "dict so that it flattens as flatten_obs does"
            )
