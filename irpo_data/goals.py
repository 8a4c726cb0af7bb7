"""Task cards and goal grids.

A task card (``datasets/<task>.toml``) names the environment, the goal field of the observation,
the goal grid, the default indicator f and the trainers' hyperparameters. The grid is what boost
keys on: a goal g is snapped to the cell whose centre is nearest on every axis, and the cell's
``goal_key`` is its row-major index over the axes (paper App. F, Table 5).
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from irpo_data.errors import InvalidData, UnknownTask

CARDS_DIR = Path(__file__).resolve().parent.parent / "datasets"


@dataclass(frozen=True)
class Axis:
    """One goal dimension: the cell centres are ``start + i * step`` for ``i < count``."""

    name: str
    start: float
    step: float
    count: int

    @property
    def values(self) -> np.ndarray:
        return self.start + self.step * np.arange(self.count)

    @property
    def low(self) -> float:
        """The lower edge of the first cell."""
        return self.start - self.step / 2

    @property
    def high(self) -> float:
        """The upper edge of the last cell."""
        return self.start + self.step * (self.count - 0.5)


@dataclass(frozen=True)
class GoalGrid:
    axes: tuple[Axis, ...]

    @property
    def size(self) -> int:
        """Number of cells (4096 for reach, 50715 for attitude)."""
        return int(np.prod([a.count for a in self.axes]))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.count for a in self.axes)

    def cell_index(self, goals: np.ndarray) -> np.ndarray:
        """Per-axis cell indices (N, d) of goals (N, d), clipped to the grid."""
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, len(self.axes))
        starts = np.array([a.start for a in self.axes])
        steps = np.array([a.step for a in self.axes])
        counts = np.array([a.count for a in self.axes])
        return np.clip(np.rint((goals - starts) / steps), 0, counts - 1).astype(np.int64)

    def goal_key(self, goals: np.ndarray) -> np.ndarray:
        """The row-major cell index of each goal, after :meth:`check` has accepted them."""
        return np.ravel_multi_index(self.cell_index(goals).T, self.shape).astype(np.int64)

    def centers(self, keys: np.ndarray | None = None) -> np.ndarray:
        """Cell centres (N, d) of ``keys`` (all cells in key order when None)."""
        keys = np.arange(self.size) if keys is None else np.asarray(keys, dtype=np.int64)
        idx = np.unravel_index(keys, self.shape)
        return np.stack([a.start + a.step * i for a, i in zip(self.axes, idx, strict=True)], 1)

    def check(self, goals: np.ndarray, what: str = "goal") -> None:
        """Refuse goals outside the grid's cells, saying which goal, axis and by how much."""
        goals = np.asarray(goals, dtype=np.float64)
        if goals.ndim != 2 or goals.shape[1] != len(self.axes):
            raise InvalidData(
                f"{what}s have shape {goals.shape}, the grid has {len(self.axes)} axes "
                f"({', '.join(a.name for a in self.axes)})"
            )
        if not np.isfinite(goals).all():
            row = int(np.flatnonzero(~np.isfinite(goals).all(1))[0])
            raise InvalidData(f"{what} {row} is not finite: {goals[row].tolist()}")
        tol = 1e-6
        for j, axis in enumerate(self.axes):
            below = axis.low - tol - goals[:, j]
            above = goals[:, j] - axis.high - tol
            for gap, side in ((below, "below"), (above, "above")):
                bad = np.flatnonzero(gap > 0)
                if bad.size:
                    i = int(bad[np.argmax(gap[bad])])
                    raise InvalidData(
                        f"{what} {i} is off the grid: {axis.name}={goals[i, j]:.6g} is "
                        f"{gap[i] + tol:.4g} {side} the grid's range "
                        f"[{axis.low:.6g}, {axis.high:.6g}] ({bad.size} {what}s off the grid)"
                    )


@dataclass(frozen=True)
class TaskCard:
    """What the data layer needs of a task; ``raw`` keeps the whole card for the trainers."""

    name: str
    env_id: str
    goal_field: str | None
    default_f: str
    default_key: str
    grid: GoalGrid | None
    difficulty_x0: tuple[float, ...] | None = None
    difficulty_alpha: tuple[float, ...] | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def difficulty(self, goals: np.ndarray) -> np.ndarray | None:
        """Goal difficulty, paper Eq. 11:
        ``d(g) = prod_i alpha_i + (1 - alpha_i) * |g_i - x0_i| / (max_i - min_i)``.
        None when the card defines no difficulty."""
        if self.difficulty_x0 is None or self.grid is None:
            return None
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, len(self.grid.axes))
        x0 = np.array(self.difficulty_x0)
        alpha = np.array(self.difficulty_alpha)
        span = np.array([a.step * (a.count - 1) for a in self.grid.axes])
        return np.prod(alpha + (1 - alpha) * np.abs(goals - x0) / span, axis=1)


def cards_dir() -> Path:
    """``IRPO_TASKS`` when set, else the repository's ``datasets/``."""
    return Path(os.environ.get("IRPO_TASKS", CARDS_DIR))


def list_tasks() -> list[str]:
    return sorted(p.stem for p in cards_dir().glob("*.toml"))


def load_task(name: str) -> TaskCard:
    """The task card ``name``; :class:`UnknownTask` lists the known ones."""
    return _load_task(str(cards_dir()), name)


@cache
def _load_task(folder: str, name: str) -> TaskCard:
    path = Path(folder) / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(list_tasks()) or "none"
        raise UnknownTask(f"unknown task {name!r}; known tasks: {known}")
    raw = tomllib.loads(path.read_text())
    axes = tuple(Axis(a["name"], float(a["start"]), float(a["step"]), int(a["count"]))
                 for a in raw.get("grid", []))
    diff = raw.get("difficulty")
    return TaskCard(
        name=raw["name"],
        env_id=raw["env_id"],
        goal_field=raw.get("goal_field"),
        default_f=raw.get("default_f", "neg_length"),
        default_key=raw.get("default_key", "goal" if axes else "none"),
        grid=GoalGrid(axes) if axes else None,
        difficulty_x0=tuple(diff["x0"]) if diff else None,
        difficulty_alpha=tuple(diff["alpha"]) if diff else None,
        raw=raw,
    )
