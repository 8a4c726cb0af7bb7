"""A policy artifact: SB3 ``ActorCriticPolicy`` weights and the recipe to rebuild it, no pickle.

Layout of an artifact folder (the store keeps one under ``policies/<id>/``)::

    <folder>/
      weights.pt     torch state_dict of the policy (tensors only; read with weights_only=True)
      policy.json    {"format": "irpo-policy/1",
                      "spec":    how to rebuild the policy (spaces, net_arch, activation, use_sde,
                                 observation normalisation stats, ...),
                      "meta":    whatever the caller passed (trained on which version, how),
                      "weights": {"file": "weights.pt", "sha256": ..., "bytes": ...}}

``policy.json`` is written last, so a folder without it is not an artifact. Loading checks the
sha256 of ``weights.pt`` before reading it: a truncated or altered file raises
:class:`~irpo_data.base.errors.IntegrityError`.

The ``spec`` is also how the trainers build policies (:func:`new_spec`, :func:`build_policy`), so a
policy that BC trains, PPO fine-tunes and this module reloads is the same class with the same
constructor arguments every time.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor

from irpo_data.base import fsutil
from irpo_data.base.errors import IntegrityError, InvalidData
from irpo_data.core.policies import check_policy_files
from irpo_train.base.checks import check_net_arch

FORMAT = "irpo-policy/1"
WEIGHTS_FILE = "weights.pt"
META_FILE = "policy.json"

# Activations a spec may name: rebuilt by name, never unpickled.
_ACTIVATIONS: dict[str, type[th.nn.Module]] = {
    cls.__name__: cls
    for cls in (th.nn.Tanh, th.nn.ReLU, th.nn.ELU, th.nn.LeakyReLU, th.nn.GELU, th.nn.SiLU)
}


class ObsNormalizer(BaseFeaturesExtractor):
    """Features ``clip((obs − mean) / std, −clip, clip)`` with frozen statistics.

    The statistics are buffers (saved in the state_dict, never trained), so normalisation travels
    with the policy: BC computes them on its dataset, PPO and evaluation reuse them unchanged.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        mean: Sequence[float],
        std: Sequence[float],
        clip: float = 10.0,
    ) -> None:
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.flatten = th.nn.Flatten()
        self.clip = float(clip)
        self.register_buffer("mean", th.as_tensor(np.asarray(mean, dtype=np.float32)))
        self.register_buffer("std", th.as_tensor(np.asarray(std, dtype=np.float32)))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        z = (self.flatten(observations) - self.mean) / self.std
        return th.clamp(z, -self.clip, self.clip)


# --------------------------------------------------------------------------- spec


def _floats(a: np.ndarray) -> list[float | str]:
    """Floats for strict JSON: ±inf become the strings "inf" / "-inf"."""
    return [float(x) if np.isfinite(x) else ("inf" if x > 0 else "-inf") for x in a.ravel()]


def _box_to_json(box: spaces.Space, what: str) -> dict[str, Any]:
    if not isinstance(box, spaces.Box):
        raise InvalidData(
            f"{what} space must be a Box, got {type(box).__name__} "
            "(wrap dict observations in gymnasium.wrappers.FlattenObservation)"
        )
    return {
        "shape": list(box.shape),
        "dtype": str(box.dtype),
        "low": _floats(box.low),
        "high": _floats(box.high),
    }


def _box_from_json(d: dict[str, Any]) -> spaces.Box:
    shape, dtype = tuple(d["shape"]), np.dtype(d["dtype"])
    low = np.array([float(x) for x in d["low"]], dtype=dtype).reshape(shape)
    high = np.array([float(x) for x in d["high"]], dtype=dtype).reshape(shape)
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


def new_spec(
    observation_space: spaces.Space,
    action_space: spaces.Space,
    *,
    net_arch: list[int] | dict[str, list[int]],
    use_sde: bool,
    activation: str = "Tanh",
    log_std_init: float = 0.0,
    obs_mean: np.ndarray | None = None,
    obs_std: np.ndarray | None = None,
) -> dict[str, Any]:
    """The JSON recipe of an ``ActorCriticPolicy`` (an MLP on a flat Box observation)."""
    if activation not in _ACTIVATIONS:
        raise InvalidData(f"unknown activation {activation!r}; one of {sorted(_ACTIVATIONS)}")
    obs_norm = None
    if obs_mean is not None:
        std = np.asarray(obs_std, dtype=np.float32)
        obs_norm = {"mean": _floats(np.asarray(obs_mean, np.float32)), "std": _floats(std)}
    return {
        "class": "ActorCriticPolicy",
        "observation_space": _box_to_json(observation_space, "observation"),
        "action_space": _box_to_json(action_space, "action"),
        "net_arch": net_arch,
        "activation": activation,
        "use_sde": bool(use_sde),
        "log_std_init": float(log_std_init),
        "full_std": True,
        "use_expln": False,
        "squash_output": False,
        "obs_norm": obs_norm,
    }


def policy_spec(policy: ActorCriticPolicy) -> dict[str, Any]:
    """Read the spec back off a built policy (the inverse of :func:`build_policy`)."""
    if type(policy) is not ActorCriticPolicy or not policy.share_features_extractor:
        raise InvalidData(f"can only save an MLP ActorCriticPolicy, got {type(policy).__name__}")
    obs_mean = obs_std = None
    if policy.features_extractor_class is ObsNormalizer:
        extractor = policy.features_extractor
        obs_mean, obs_std = extractor.mean.cpu().numpy(), extractor.std.cpu().numpy()
    elif policy.features_extractor_class is not FlattenExtractor:
        raise InvalidData(f"cannot save features extractor {policy.features_extractor_class}")
    spec = new_spec(
        policy.observation_space,
        policy.action_space,
        net_arch=policy.net_arch,
        use_sde=policy.use_sde,
        activation=policy.activation_fn.__name__,
        log_std_init=policy.log_std_init,
        obs_mean=obs_mean,
        obs_std=obs_std,
    )
    if policy.use_sde:
        spec.update({k: bool(policy.dist_kwargs[k]) for k in ("full_std", "use_expln")})
        spec["squash_output"] = bool(policy.dist_kwargs["squash_output"])
    return spec


def policy_kwargs(spec: dict[str, Any]) -> dict[str, Any]:
    """The ``ActorCriticPolicy`` keyword arguments of a spec (PPO's ``policy_kwargs``)."""
    kwargs: dict[str, Any] = {
        "net_arch": spec["net_arch"],
        "activation_fn": _ACTIVATIONS[spec["activation"]],
        "log_std_init": spec["log_std_init"],
        "full_std": spec["full_std"],
        "use_expln": spec["use_expln"],
        "squash_output": spec["squash_output"],
    }
    if spec["obs_norm"] is not None:
        kwargs["features_extractor_class"] = ObsNormalizer
        kwargs["features_extractor_kwargs"] = {
            "mean": [float(x) for x in spec["obs_norm"]["mean"]],
            "std": [float(x) for x in spec["obs_norm"]["std"]],
        }
    return kwargs


def build_policy(spec: dict[str, Any], lr: float = 1e-3, device: str = "cpu") -> ActorCriticPolicy:
    """A fresh (randomly initialised) policy from a spec; its optimizer is Adam at ``lr``. Its
    size is checked first (:func:`check_net_arch`)."""
    net_arch = spec["net_arch"]
    shape = spec["observation_space"]["shape"], spec["action_space"]["shape"]
    for layers in (net_arch.values() if isinstance(net_arch, dict) else [net_arch]):
        check_net_arch(layers, math.prod(shape[0]), math.prod(shape[1]))
    policy = ActorCriticPolicy(
        _box_from_json(spec["observation_space"]),
        _box_from_json(spec["action_space"]),
        lambda _: lr,
        use_sde=spec["use_sde"],
        **policy_kwargs(spec),
    )
    return policy.to(device)


# --------------------------------------------------------------------------- files


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_policy(policy: ActorCriticPolicy, folder: str | Path, meta: dict | None = None) -> Path:
    """Write ``weights.pt`` then ``policy.json`` into ``folder`` (created if missing)."""
    folder = Path(folder)
    spec = policy_spec(policy)
    try:
        json.dumps(meta or {}, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise InvalidData(f"policy meta is not plain JSON: {e}") from None
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    buffer = io.BytesIO()
    th.save(state, buffer)
    weights = buffer.getvalue()
    _write_atomic(folder / WEIGHTS_FILE, weights)
    record = {
        "format": FORMAT,
        "spec": spec,
        "meta": meta or {},
        "weights": {
            "file": WEIGHTS_FILE,
            "sha256": hashlib.sha256(weights).hexdigest(),
            "bytes": len(weights),
        },
    }
    text = json.dumps(record, indent=2, allow_nan=False) + "\n"
    _write_atomic(folder / META_FILE, text.encode())
    return folder


def read_policy_record(folder: str | Path) -> dict[str, Any]:
    """The parsed ``policy.json`` of an artifact (spec, meta, weights checksum)."""
    path = Path(folder) / META_FILE
    try:
        record = fsutil.parse_json(fsutil.read_regular(path, fsutil.JSON_MAX_BYTES))
    except FileNotFoundError:
        raise IntegrityError(f"{folder} is not a policy artifact: {META_FILE} is missing") from None
    except fsutil.NotRegular as e:
        raise IntegrityError(f"{e}; refused") from None
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise IntegrityError(f"{path} is unreadable: {e}") from None
    ok = isinstance(record, dict) and record.get("format") == FORMAT
    if (
        not ok
        or not isinstance(record.get("spec"), dict)
        or "sha256" not in record.get("weights", {})
    ):
        raise IntegrityError(f"{path} is not a complete {FORMAT} record")
    return record


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def load_policy(folder: str | Path, device: str = "cpu") -> ActorCriticPolicy:
    """Rebuild the policy saved in ``folder``, in eval mode. A stored policy (a folder with a
    card) has every file checked against its card first
    (:func:`irpo_data.core.policies.check_policy_files`); then the weights' sha256 is checked."""
    folder = Path(folder)
    if (folder / "card.json").exists() or os.path.islink(folder / "card.json"):
        check_policy_files(folder)
    record = read_policy_record(folder)
    path = folder / WEIGHTS_FILE
    expected = record["weights"].get("bytes")
    try:  # a FIFO, a device, or more bytes than policy.json records: refused before reading
        data = fsutil.read_regular(path, expected if isinstance(expected, int) else None)
    except fsutil.NotRegular as e:
        raise IntegrityError(f"policy weights {e}; refused") from None
    except OSError as e:
        raise IntegrityError(f"policy weights {path} are unreadable: {e.strerror}") from None
    if hashlib.sha256(data).hexdigest() != record["weights"]["sha256"]:
        raise IntegrityError(
            f"policy weights {path} do not match their checksum "
            f"({len(data)} bytes, expected {record['weights']['bytes']}); the file is corrupt"
        )
    try:
        state = th.load(io.BytesIO(data), map_location=device, weights_only=True)
    except pickle.UnpicklingError:
        raise IntegrityError(f"policy weights {path} hold more than tensors; refused") from None
    except (RuntimeError, EOFError, ValueError) as e:
        raise IntegrityError(f"policy weights {path} do not load: {_first_line(e)}") from None
    try:
        policy = build_policy(record["spec"], device=device)
        policy.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as e:
        raise IntegrityError(f"policy artifact {folder} does not load: {_first_line(e)}") from None
    policy.set_training_mode(False)
    return policy
