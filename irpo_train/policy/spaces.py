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


def _kind(space: spaces.Space) -> str:
    from minari.dataset.minari_storage import is_image_space

    if isinstance(space, spaces.Box) and is_image_space(space):
        return "image Box"
    return type(space).__name__


def check_trainable(observation_space: spaces.Space, action_space: spaces.Space,
                    what: str) -> None:
    """Refuse, in one line, spaces BC and KL-PPO cannot train on.

    They train a Gaussian policy over a flat float vector: the action must be a float
    :class:`~gymnasium.spaces.Box`; the observation a Box, or a Dict of Boxes, which
    :func:`flatten_obs` flattens as ``FlattenObservation`` does. Text has no numeric layout,
    and a Discrete, MultiDiscrete, Tuple or nested Dict would flatten one way for PPO (one-hot)
    and another for BC (the stored integers)."""
    if not isinstance(action_space, spaces.Box):
        raise InvalidData(f"{what} has {_kind(action_space)} actions; the trainers here train "
                          "continuous (float Box) actions only")
    if np.dtype(action_space.dtype).kind != "f":
        raise InvalidData(f"{what} has {action_space.dtype} Box actions; the trainers here "
                          "train continuous (float Box) actions only")
    leaves = (observation_space.spaces if isinstance(observation_space, spaces.Dict)
              else {"": observation_space})
    for key, leaf in leaves.items():
        if not isinstance(leaf, spaces.Box):
            where = f"observation {key!r}" if key else "observations"
            raise InvalidData(f"{what} has {_kind(leaf)} {where}; the trainers here train on "
                              "Box observations (or a Dict of them) only")


def check_trainable_columns(spec: dict, what: str) -> None:
    """Refuse, in one line, a version whose stored columns BC cannot train on: a dict action,
    non-float actions, observations of strings (Text), encoded frames or one integer per step
    (a Discrete). ``spec`` is the version's step schema."""
    action = spec["action"]
    if "fields" in action:
        raise InvalidData(f"{what} has Dict or Tuple actions ({', '.join(action['fields'])}); "
                          "the trainers here train continuous (float Box) actions only")
    kinds = {"string": "Text", "binary": "JPEG-encoded image"}
    if not str(action["dtype"]).startswith("float"):
        kind = kinds.get(action["dtype"], f"{action['dtype']} (discrete)")
        raise InvalidData(f"{what} has {kind} actions; the trainers here train continuous "
                          "actions only")
    obs = spec["obs"].get("fields", {"": spec["obs"]})
    for key, leaf in obs.items():
        where = f"observation {key!r}" if key else "observations"
        if leaf["dtype"] in kinds:
            raise InvalidData(f"{what} has {kinds[leaf['dtype']]} {where}; the trainers here "
                              "train on numeric observations only")
        if not leaf["shape"] and np.dtype(leaf["dtype"]).kind in "iu":
            raise InvalidData(f"{what} has Discrete {where}; the trainers here train on Box "
                              "observations (or a Dict of them) only")
        if "/" in key:
            raise InvalidData(f"{what} has nested {where}; the trainers here train on Box "
                              "observations (or a flat Dict of them) only")
