"""The paper's four tasks as Gymnasium environments, and their demonstrators.

Importing this package registers the envs that the task cards define (``entry_point``, with the
card's ``max_episode_steps``): ``irpo/Reach-v0`` (:mod:`irpo_train.tasks.reach`) and
``irpo/Attitude-v0`` (:mod:`irpo_train.tasks.attitude`). One definition of a task: its card.

``make_env(task)`` builds the env of a task name — "reach", "attitude", "halfcheetah" (Gymnasium's
``HalfCheetah-v5``), "hopper" (``Hopper-v5``) — with its time limit; ``make_demonstrator(task)``
the task's demonstrator D_E: an object with ``reset()`` (call at each episode start) and
``__call__(obs) -> action`` (float32). The goal-conditioned envs take
``reset(options={"goal": g})`` and put ``is_success`` in every step's info.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from irpo_data.base.errors import UnknownTask
from irpo_data.task.card import TaskCard, card_source, known_cards, load_task
from irpo_train.tasks.card_code import card_class


class Demonstrator(Protocol):
    """What :func:`make_demonstrator` returns."""

    def reset(self) -> None: ...

    def __call__(self, obs: Any) -> np.ndarray: ...


def _cards() -> list[TaskCard]:
    return known_cards()  # a card that does not load is skipped (and named by `cards`)


TASK_ENVS: dict[str, str] = {c.name: c.env_id for c in _cards()}
"""Task name → Gymnasium id, from the task cards."""

DEMONSTRATORS: dict[str, dict[str, str]] = {c.name: c.demonstrators for c in _cards()
                                            if c.demonstrators}
"""Task name → demonstrator name → ``module:Class``, from the cards' ``[demonstrators]``
(imported when asked for, so that importing this package loads neither PyBullet nor JSBSim).
The MuJoCo tasks' D_E is imported data (D4RL)."""


def _register() -> None:
    """Register the env of every shipped card that defines one (``entry_point``), with the
    card's ``max_episode_steps``, imported when first made; the MuJoCo envs are Gymnasium's
    own. Other cards' envs are registered by :func:`registered_card`, where their code is
    checked (:mod:`irpo_train.tasks.card_code`)."""
    for card in _cards():
        if card.entry_point and card.env_id not in gym.registry and \
                card_source(card.name) == "built-in":
            gym.register(card.env_id, entry_point=card.entry_point,
                         max_episode_steps=card.max_episode_steps)


_register()


def registered_card(task: str) -> TaskCard:
    """The task's card (built-in, added or installed: :func:`irpo_data.task.card.load_task`),
    its env registered on first use when the card defines it (``entry_point``)."""
    card = load_task(task)
    if card.entry_point and card.env_id not in gym.registry:
        card_class(card, "env", card.entry_point, "env")  # trusted, imported and of its kind
        # by name, as the shipped cards register (an env spec holding a class does not
        # serialise); gym.make finds the module already imported
        gym.register(card.env_id, entry_point=card.entry_point,
                     max_episode_steps=card.max_episode_steps)
    return card


def make_env(task: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` of the task card's env id, keyword arguments passed on. A card of an env
    that Gymnasium does not know (not installed here) is one line naming the id."""
    card = registered_card(task)
    if card.env_id not in gym.registry:
        raise UnknownTask(f"task {task!r} names the env {card.env_id!r}, which Gymnasium does "
                          "not know here (not installed, or its card has no entry_point)")
    if card.max_episode_steps and "max_episode_steps" not in kwargs and not card.entry_point:
        kwargs["max_episode_steps"] = card.max_episode_steps
    return gym.make(card.env_id, **kwargs)


def make_demonstrator(task: str, name: str = "pid") -> Demonstrator:
    """A fresh demonstrator ``name`` of ``task`` (its card's ``[demonstrators]``)."""
    card = registered_card(task)
    if not card.demonstrators:
        raise UnknownTask(f"task {task!r} has no built-in demonstrator (its demonstrations are "
                          f"imported data); tasks with one: {', '.join(sorted(DEMONSTRATORS))}")
    if name not in card.demonstrators:
        raise UnknownTask(f"unknown demonstrator {name!r} for task {task!r}; known: "
                          f"{', '.join(sorted(card.demonstrators))}")
    return card_class(card, f"demonstrator {name}", card.demonstrators[name], "demonstrator")()


__all__ = ["TASK_ENVS", "DEMONSTRATORS", "Demonstrator", "make_env", "make_demonstrator"]
