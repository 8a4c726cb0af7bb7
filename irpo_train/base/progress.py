"""How long jobs show progress: the :class:`Reporter` a command passes in, and an SB3 callback
that reports PPO's environment steps to a bar."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Protocol

from stable_baselines3.common.callbacks import BaseCallback


class Bar(Protocol):
    def update(self, completed: int, info: str = "") -> None: ...

    def close(self) -> None: ...


class Reporter:
    """What shows the progress of rollouts, BC and PPO; this default shows nothing. The CLI
    passes one that draws bars on stderr (a line every few seconds off a terminal)."""

    def rollout(self, label: str, total: int, task=None):
        """A context manager yielding a callback for
        :class:`~irpo_train.rollouts.rollout.RolloutStats` (or None), over ``total`` goals (the
        episodes of one goal where ``task``, an :class:`irpo_train.task.task.Task`, has one cell;
        successes counted where it defines them)."""
        return contextlib.nullcontext(None)

    def play(self, label: str, total: int):
        """A context manager yielding a callback for the
        :class:`~irpo_train.rollouts.rollout.RolloutStats` of play recordings (or None), over
        ``total`` flights."""
        return contextlib.nullcontext(None)

    def epochs(self, label: str, total: int):
        """A context manager yielding a callback for BC's epoch logs (or None)."""
        return contextlib.nullcontext(None)

    def ppo(self, label: str):
        """An SB3 callback for a PPO run, or None."""
        return None

    def notice(self, line: str) -> None:
        """A line for the user (the CLI's: on stderr); this default drops it."""


WATCHED = (("select/return_mean", "return", "{:.2f}"), ("select/success_rate", "success", "{:.2f}"),
           ("train/kl_to_ref", "kl_to_ref", "{:.4f}"))
"""What the bar shows beside the steps: the latest checkpoint's score and KL to π_ref."""


class ProgressCallback(BaseCallback):
    """Steps done of the run, with the latest checkpoint's return and success (checkpoint
    selection records them) and the latest ``train/kl_to_ref``, once the logger has them.

    ``open_bar(total)`` makes the bar when training starts (the CLI's: a rich bar on a
    terminal, a line every few seconds elsewhere)."""

    def __init__(self, open_bar: Callable[[int | None], Bar], every: int = 64):
        super().__init__()
        self.open_bar, self.every = open_bar, every
        self._bar: Bar | None = None
        self._seen: dict[str, float] = {}

    def _on_training_start(self) -> None:
        self._bar = self.open_bar(self.locals.get("total_timesteps"))

    def _on_step(self) -> bool:
        if self._bar is not None and self.num_timesteps % self.every == 0:
            self._bar.update(self.num_timesteps, self.info())
        return True

    def info(self) -> str:
        """``return -12.31 success 0.97 kl_to_ref 0.0123``: what the logger has had so far (it
        forgets its values at each dump; the bar keeps the latest)."""
        logged = self.logger.name_to_value
        self._seen.update({key: logged[key] for key, _, _ in WATCHED if key in logged})
        return " ".join(f"{label} {fmt.format(self._seen[key])}" for key, label, fmt in WATCHED
                        if key in self._seen)

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.update(self.num_timesteps)
            self._bar.close()
            self._bar = None
