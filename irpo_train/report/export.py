"""Policies outside the tool: one that acts on the env's own observations, and files other tools
read.

``load_policy(ref, store=...)`` gives a :class:`LoadedPolicy` whose ``predict`` takes the env's
observation as the env returns it (a dict, flattened here in the project's one layout:
:mod:`irpo_train.policy.spaces`; or a flat array), with the Gymnasium id to run it in.
``export_sb3`` writes a zip that Stable-Baselines3 reads with ``PPO.load`` (the same weights;
its ``predict`` takes the flattened observation, what ``FlattenObservation`` of the env gives),
and ``export_weights`` a folder of the policy's own files (weights, recipe, card; no pickle), which
``irpo-data eval --policy FOLDER`` checks against its card and evaluates.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

import irpo_data
from irpo_data.base.errors import InvalidData, NameExists
from irpo_data.base.outputs import OutputFolder, check_file, write_file
from irpo_train.policy.policy_io import load_policy as load_folder
from irpo_train.policy.policy_io import policy_kwargs, policy_spec
from irpo_train.policy.spaces import flatten_obs
from irpo_train.task.task import Task
from irpo_train.tasks import registered_card


@dataclass
class LoadedPolicy:
    """A stored policy ready to act: ``predict(obs)`` on the env's own observations."""

    policy: Any
    """The Stable-Baselines3 ``ActorCriticPolicy`` (flat observations)."""
    card: dict[str, Any]
    folder: Path

    @property
    def task(self) -> str | None:
        return self.card.get("task")

    @property
    def env_id(self) -> str:
        """The Gymnasium id of the task's env: ``gym.make(policy.env_id)`` runs it."""
        return registered_card(self.task).env_id  # a card's own env is registered here

    def make_env(self, **kwargs: Any):
        """The task's env (:meth:`irpo_train.task.task.Task.make_env`)."""
        return Task.of(self.task).make_env(**kwargs)

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3's ``predict``, on a dict observation (one, or a batch of arrays) or a flat one."""
        flat = flatten_obs(obs) if isinstance(obs, dict) else obs
        return self.policy.predict(flat, state, episode_start, deterministic)


def load_policy(ref: str | os.PathLike, store: Any = None, device: str = "cpu") -> LoadedPolicy:
    """The policy ``ref`` names: a name, id or id prefix in ``store`` (a :class:`Store` or its
    path; default ``$IRPO_STORE``, else ./irpo-store), or a policy folder. Every file is checked
    against its card first."""
    folder = Path(ref)
    if not (folder.is_dir() and (folder / "card.json").is_file()):
        if store is None or isinstance(store, str | os.PathLike):
            store = irpo_data.open_store(store)
        folder = store.policies.get(str(ref)).folder
    policy = load_folder(folder, device=device)
    return LoadedPolicy(policy, json.loads((folder / "card.json").read_text()), folder)


def export_sb3(loaded: LoadedPolicy, out: str | os.PathLike, overwrite: bool = False) -> Path:
    """``out`` (a ``.zip``) as Stable-Baselines3's ``PPO.save`` writes it, from the policy's
    weights and recipe, and the policy's card beside it (``<out>.card.json``). Both paths are
    checked before any work and written whole through the one writer of every output
    (:func:`irpo_data.base.outputs.write_file`: never through a link, never into a store)."""

    out = _target(out, ".zip", overwrite)
    card = _target(out.with_name(out.name + CARD_SUFFIX), CARD_SUFFIX, overwrite)
    spec = policy_spec(loaded.policy)
    model = PPO(ActorCriticPolicy, env=None, _init_setup_model=False, device="cpu",
                policy_kwargs=policy_kwargs(spec), use_sde=spec["use_sde"])
    model.observation_space = loaded.policy.observation_space
    model.action_space = loaded.policy.action_space
    model.policy, model.n_envs = loaded.policy, 1

    def save(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file object: SB3 adds no suffix of its own
            model.save(fh)

    write_file(out, save, "export")
    write_file(card, lambda tmp: shutil.copyfile(loaded.folder / "card.json", tmp), "export")
    return out


def export_weights(loaded: LoadedPolicy, out: str | os.PathLike,
                   overwrite: bool = False) -> Path:
    """A folder of the policy's own files (weights, recipe, card; no pickle): those its card
    pins, and the card. A new or empty folder is written whole (staged beside it, then
    renamed); an existing one only with ``overwrite``, and then only the policy's files are
    replaced (files of others in it are kept; :class:`irpo_data.base.outputs.OutputFolder`)."""
    names = sorted({*loaded.card.get("files", {}), "card.json"})
    with OutputFolder(out, "policy export", overwrite=overwrite, reuse=False) as folder:
        folder.check(names)
        for name in names:
            folder.write(name, lambda tmp, name=name: shutil.copyfile(loaded.folder / name, tmp))
    return folder.path


CARD_SUFFIX = ".card.json"


def _target(out: str | os.PathLike, suffix: str, overwrite: bool) -> Path:
    """``out`` checked as a new file of an export (:func:`irpo_data.base.outputs.check_file`;
    an existing one only with ``overwrite``)."""
    out = Path(out)
    if not out.name.endswith(suffix):
        raise InvalidData(f"{out}: a Stable-Baselines3 file ends in {suffix}")
    check_file(out, "export")
    if out.exists() and not overwrite:
        raise NameExists(f"{out} exists; pick a new path or pass --overwrite")
    return out
