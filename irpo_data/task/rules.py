"""A task's success rule and reward, and where relabelled segments start, as the card states them.

These are properties of the data, not of a simulator: ``irpo-data relabel`` reads them to turn
play data into goal demonstrations without running the environment, and the environments that
the project defines (``irpo_train.tasks.attitude``) take their rule from here, so that the two
cannot disagree.

``[success]`` in a card::

    rule = "velocity_vector"   # the one rule kind so far (the attitude task, paper App. C.3)
    window = 10                # agent steps averaged: success when the means over the last
    speed_tolerance = 10.0     # `window` steps of |v - v_g| (m/s) and of the angle between the
    angle_tolerance = 3.0      # velocity vector and the goal's (deg) are both below these
    achieved_field = "achieved_goal"

``[relabel]`` says which states count as the task's start (bounds on raw values, ``raw = stored
* scale + offset``), which goal axis is turned so that every segment starts at the task's start
heading, which stored angles turn with it, and how long an agent step lasts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from irpo_data.base.errors import InvalidData

RULES = ("velocity_vector",)


def defines_success(card) -> bool:
    """Whether the task (a :class:`~irpo_data.task.card.TaskCard`, or None) says what success
    is: a goal grid (its env reports reaching each goal) or a ``[success]`` rule. Where it does
    not (the MuJoCo tasks, a card derived from a dataset's env), a stored False means
    "undefined", and no success rate is reported."""
    return card is not None and (card.grid is not None or "success" in card.raw)


def measured_by_return(card) -> bool:
    """Whether the task's own measure is the return: one cell (no grid) and no success rule,
    as the MuJoCo tasks and every card derived from a dataset's env. Such a task is reported by
    its return; goal coverage and success rates do not apply to it."""
    return card is not None and card.grid is None and not defines_success(card)


def velocity_angle(mu: np.ndarray, chi: np.ndarray, mu_g: np.ndarray, chi_g: np.ndarray
                   ) -> np.ndarray:
    """Angle in degrees between the directions (μ, χ) and (μ_g, χ_g) (flight-path angle and
    azimuth, deg): ``atan2(|d × d_g|, d · d_g)`` with ``d = (cos μ cos χ, cos μ sin χ, -sin μ)``,
    accurate near 0 where ``arccos`` is not."""
    (n, e, d), (n_g, e_g, d_g) = direction_components(mu, chi), direction_components(mu_g, chi_g)
    cross = np.sqrt((e * d_g - d * e_g) ** 2 + (d * n_g - n * d_g) ** 2
                    + (n * e_g - e * n_g) ** 2)
    return np.degrees(np.arctan2(cross, n * n_g + e * e_g + d * d_g))


def direction_components(mu: np.ndarray, chi: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(north, east, down) components of unit vectors at flight-path angles ``mu`` and
    azimuths ``chi`` (deg)."""
    mu, chi = np.radians(mu), np.radians(chi)
    return np.cos(mu) * np.cos(chi), np.cos(mu) * np.sin(chi), -np.sin(mu)


def reward_from_errors(angle: np.ndarray, speed_error: np.ndarray) -> np.ndarray:
    """The attitude reward (the authors' code, a form of paper Eq. 10 with w_v = w_d = 0.5) of
    angles (deg) and speed errors (m/s): ``-0.5 (angle/180)^0.5 - 0.5 min(|Δv|/100, 1)^0.5``."""
    return (-0.5 * np.sqrt(np.asarray(angle) / 180.0)
            - 0.5 * np.sqrt(np.minimum(np.abs(speed_error) / 100.0, 1.0)))


def wrap_degrees(x: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to [-180, 180)."""
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class SuccessRule:
    """``velocity_vector``: over the last ``window`` steps, mean |v - v_g| < ``speed_tolerance``
    and mean ∠(velocity, goal velocity) < ``angle_tolerance``, goals being (v, μ, χ)."""

    rule: str
    window: int
    speed_tolerance: float
    angle_tolerance: float
    achieved_field: str = "achieved_goal"

    def errors(self, achieved: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(|v - v_g|, angle) of states (N, 3) against goals (M, 3): two (N, M) arrays."""
        a, g = np.asarray(achieved, np.float64), np.asarray(goals, np.float64)
        speed = np.abs(a[:, None, 0] - g[None, :, 0])
        angle = velocity_angle(a[:, None, 1], a[:, None, 2], g[None, :, 1], g[None, :, 2])
        return speed, angle

    def satisfied(self, window: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Which goals (M, 3) the ``window`` of states (W, 3) satisfies: a bool mask (M,)."""
        speed, angle = self.errors(window, goals)
        return ((speed.mean(0) < self.speed_tolerance)
                & (angle.mean(0) < self.angle_tolerance))

    def reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The step reward of states (N, 3) for one goal (3,): :func:`reward_from_errors`."""
        speed, angle = self.errors(achieved, np.asarray(goal).reshape(1, -1))
        return reward_from_errors(angle[:, 0], speed[:, 0])


@dataclass(frozen=True)
class StartBound:
    """``low <= stored[field][..., index] * scale + offset <= high`` (``index`` None: a flat
    field)."""

    field: str
    index: int | None
    low: float
    high: float
    scale: float = 1.0
    offset: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class TurnedAngle:
    """A stored angle that turns with the heading: raw degrees = stored * scale."""

    field: str
    index: int
    scale: float = 1.0


@dataclass(frozen=True)
class RelabelRule:
    """Where segments of play data start and how they are brought to the task's start."""

    start: tuple[StartBound, ...]
    heading_axis: int
    """The goal axis (an azimuth, deg) turned so that each segment starts at ``start_heading``."""
    start_heading: float
    turned: tuple[TurnedAngle, ...]
    """Stored angles (besides the goal fields' heading axis) that turn with it."""
    step_seconds: float
    hold_steps: int = 0
    """> 0: a start demonstrates only the cells held at its first hold
    (:mod:`irpo_data.ops.relabel`)."""


def success_rule(card: Any) -> SuccessRule:
    """The card's ``[success]`` rule, or one line saying that the task has none."""
    return parse_success(_section(card, "success", "no success rule ([success] in its card): "
                                  "relabel needs one to tell which goals a segment reaches"),
                         card.name)


def relabel_rule(card: Any) -> RelabelRule:
    """The card's ``[relabel]`` section, or one line saying that the task has none."""
    return parse_relabel(_section(card, "relabel", "no start rule for segments ([relabel] in its "
                                  "card)"), card.name)


def _section(card: Any, key: str, missing: str) -> Any:
    if card.raw.get(key) is None:
        raise InvalidData(f"task {card.name!r} has {missing}")
    return card.raw[key]


def parse_success(raw: Any, task: str) -> SuccessRule:
    def bad(what: str) -> InvalidData:
        return InvalidData(f"task card {task}.toml: [success] {what}")

    keys = {"rule", "window", "speed_tolerance", "angle_tolerance", "achieved_field"}
    if not isinstance(raw, dict) or set(raw) - keys:
        raise bad(f"takes only {', '.join(sorted(keys))}")
    if raw.get("rule") not in RULES:
        raise bad(f"rule must be one of {', '.join(RULES)}, not {raw.get('rule')!r}")
    window = raw.get("window")
    if not isinstance(window, int) or isinstance(window, bool) or window < 1:
        raise bad(f"window must be an integer >= 1, not {window!r}")
    tolerances = [raw.get(k) for k in ("speed_tolerance", "angle_tolerance")]
    if not all(_number(t) and t > 0 for t in tolerances):
        raise bad("speed_tolerance and angle_tolerance must be numbers > 0")
    field = raw.get("achieved_field", "achieved_goal")
    if not isinstance(field, str) or not field:
        raise bad("achieved_field must be a field name")
    return SuccessRule(raw["rule"], window, float(tolerances[0]), float(tolerances[1]), field)


def parse_relabel(raw: Any, task: str) -> RelabelRule:
    def bad(what: str) -> InvalidData:
        return InvalidData(f"task card {task}.toml: [relabel] {what}")

    keys = {"start", "heading_axis", "start_heading", "turned", "step_seconds"}
    if not isinstance(raw, dict) or not keys <= set(raw) or set(raw) - keys - {"hold_steps"}:
        raise bad(f"needs exactly {', '.join(sorted(keys))} (and may have hold_steps)")
    hold = raw.get("hold_steps", 0)
    if not isinstance(hold, int) or isinstance(hold, bool) or hold < 0:
        raise bad(f"hold_steps must be an integer >= 0, not {hold!r}")
    starts = []
    for i, b in enumerate(raw["start"] if isinstance(raw["start"], list) else [None]):
        if not isinstance(b, dict) or not {"field", "low", "high"} <= set(b) \
                or set(b) - {"field", "index", "low", "high", "scale", "offset", "label"}:
            raise bad(f"start bound {i} needs field, low, high (and may have index, scale, "
                      "offset, label)")
        if not all(_number(b.get(k, 0)) for k in ("low", "high", "scale", "offset")) \
                or not isinstance(b.get("index", 0), int) or b["low"] > b["high"]:
            raise bad(f"start bound {i} needs numbers with low <= high and an integer index")
        starts.append(StartBound(str(b["field"]), b.get("index"), float(b["low"]),
                                 float(b["high"]), float(b.get("scale", 1.0)),
                                 float(b.get("offset", 0.0)), str(b.get("label", ""))))
    turned = []
    for i, t in enumerate(raw["turned"] if isinstance(raw["turned"], list) else [None]):
        if not isinstance(t, dict) or set(t) - {"field", "index", "scale"} \
                or not isinstance(t.get("index"), int) or not _number(t.get("scale", 1.0)):
            raise bad(f"turned angle {i} needs field and an integer index (and may have scale)")
        turned.append(TurnedAngle(str(t["field"]), t["index"], float(t.get("scale", 1.0))))
    if not isinstance(raw["heading_axis"], int) or not _number(raw["start_heading"]) \
            or not _number(raw["step_seconds"]) or raw["step_seconds"] <= 0:
        raise bad("heading_axis must be an integer, start_heading and step_seconds (> 0) numbers")
    return RelabelRule(tuple(starts), raw["heading_axis"], float(raw["start_heading"]),
                       tuple(turned), float(raw["step_seconds"]), hold)


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x)
