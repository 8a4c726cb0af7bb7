"""A Stable-Baselines3 callback that draws a rich progress bar of environment steps."""

from __future__ import annotations

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from stable_baselines3.common.callbacks import BaseCallback


class ProgressCallback(BaseCallback):
    """Steps done of the run, with the latest ``train/kl_to_ref`` when the logger has one."""

    def __init__(self, console: Console | None = None, label: str = "PPO"):
        super().__init__()
        self.console = console
        self.label = label
        self._bar: Progress | None = None
        self._task = None

    def _on_training_start(self) -> None:
        self._bar = Progress(TextColumn(self.label), BarColumn(),
                             TextColumn("{task.completed:,}/{task.total:,} steps"),
                             TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                             TimeRemainingColumn(), console=self.console)
        self._bar.start()
        total = self.locals.get("total_timesteps")
        self._task = self._bar.add_task(self.label, total=total, info="")

    def _on_step(self) -> bool:
        if self._bar is not None and self.num_timesteps % 64 == 0:
            kl = self.logger.name_to_value.get("train/kl_to_ref")
            info = "" if kl is None else f"kl_to_ref {kl:.4f}"
            self._bar.update(self._task, completed=self.num_timesteps, info=info)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=self.num_timesteps)
            self._bar.stop()
