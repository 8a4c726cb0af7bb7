"""Play data into goal demonstrations: ``irpo-data relabel PLAY --task attitude``.

Play data (paper §5.6, App. G.3.1; "play" as Wang et al., 2023a) are trajectories not flown
toward any goal. Relabelling cuts them into segments, each a demonstration of the grid cell whose
goal its end satisfies by the task's success rule (:mod:`irpo_data.task.rules`, ``[success]`` of the
card), as the environment would judge an episode aimed at that cell:

- **Starts.** A segment starts at a step whose state is within the card's ``[relabel] start``
  bounds of the task's start. Of a run of consecutive such steps only the last starts a segment
  (the moment the flight leaves the start state; an earlier one only adds steady flight).
- **Heading.** The segment is turned about the vertical so that it starts at the task's start
  heading: the goal fields' heading axis and the card's ``turned`` angles are shifted by
  ``start_heading - heading(start)`` and wrapped.
- **End.** Segment ``s..t`` (actions ``s`` to ``t``, length ``t - s + 1``) demonstrates cell g when
  the ``window`` states after actions ``t - window + 1 .. t`` satisfy g, no earlier end from ``s``
  does, the window lies inside the segment (``t - s + 1 >= window``) and the length is at most
  the task's ``max_episode_steps``. This is the environment's own rule: its episode toward g would
  end with success at ``t`` (up to the rounding of the stored float32 states, which the env
  judges in float64).
- **Holds.** With ``hold_steps`` > 0 (the card's ``[relabel]``), a start demonstrates only the
  cells of its first hold: the first end at which a cell stays satisfied ``hold_steps`` more
  steps, and the cells whose own holds begin within that many steps of it. Play passes through
  many cells on the way to the attitude it was aiming at; those passes are not demonstrations
  of them (their actions aim elsewhere).
- **Overlap.** Segments may share steps: one flight through several cells gives a demonstration
  of each, and segments from different starts may overlap. For one cell the shortest segment of
  all starts is kept (the earliest of equals), so the result holds one demonstration per cell, as
  the demonstrator's D_0 does.

Each demonstration's ``desired_goal`` is its cell's centre on every step, its rewards are the
rule's reward of the turned achieved goals, its last step terminates with success, and its
``source`` is ``relabel:<play version id>``. The play version's per-step infos are not carried
(they describe the play, not the goal).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.core.episode import Episode
from irpo_data.task.card import GoalGrid, TaskCard, load_task
from irpo_data.task.rules import (
    RelabelRule,
    SuccessRule,
    direction_components,
    relabel_rule,
    success_rule,
    velocity_angle,
    wrap_degrees,
)

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version


@dataclass(frozen=True)
class Segment:
    """Actions ``start..end`` of play episode ``episode`` demonstrate cell ``goal_key``, turned by
    ``turn`` degrees."""

    episode: int
    start: int
    end: int
    goal_key: int
    turn: float

    @property
    def length(self) -> int:
        return self.end - self.start + 1


@dataclass
class RelabelReport:
    play: str
    play_episodes: int = 0
    play_steps: int = 0
    play_hours: float = 0.0
    starts: int = 0
    segments: int = 0
    demos: int = 0
    demos_per_hour: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)


def start_steps(obs: dict[str, np.ndarray], rule: RelabelRule, window: int) -> np.ndarray:
    """Steps that start a segment: the last step of each run of consecutive states within the
    start bounds, leaving at least ``window`` actions after it. ``obs``: fields (T+1, ...)."""
    n = len(next(iter(obs.values()))) - 1  # actions
    ok = np.ones(n, bool)
    for b in rule.start:
        column = obs[b.field][:n]
        value = (column if b.index is None else column[:, b.index]) * b.scale + b.offset
        ok &= (value >= b.low) & (value <= b.high)
    last_of_run = ok & ~np.append(ok[1:], False)
    steps = np.flatnonzero(last_of_run)
    return steps[steps + window <= n]


def turn_heading(achieved: np.ndarray, axis: int, turn: float) -> np.ndarray:
    out = np.array(achieved, np.float64)
    out[:, axis] = wrap_degrees(out[:, axis] + turn)
    return out


def satisfied_windows(achieved: np.ndarray, success: SuccessRule, grid: GoalGrid,
                      last_end: int) -> dict[int, list[int]]:
    """Cell -> every end ``t`` (action index from 0, ascending) at which the states after
    actions ``t - W + 1 .. t`` satisfy it, for states ``achieved`` (L + 1, 3) of one segment
    (state 0 the start; W the rule's window; ``W - 1 <= t < min(L, last_end)``)."""
    w = success.window
    ends = np.arange(w - 1, min(len(achieved) - 1, last_end))
    if ends.size == 0:
        return {}
    states = achieved[1:]
    windows = states[ends[:, None] - np.arange(w)[::-1]]  # (K, W, 3), last = after action t
    last = windows[:, -1]
    spread = velocity_angle(windows[..., 1], windows[..., 2], last[:, None, 1],
                            last[:, None, 2]).mean(1)
    # mean_j ∠(d_j, g) >= ∠(d_last, g) - mean_j ∠(d_j, d_last): only cells within tol + spread of
    # the last direction can be reached, and only speeds within tol of the window's mean
    mu_axis, chi_axis = grid.axes[1], grid.axes[2]
    mus, chis = np.meshgrid(mu_axis.values, chi_axis.values, indexing="ij")
    n_g, e_g, d_g = (c.ravel() for c in direction_components(mus, chis))
    n, e, d = direction_components(last[:, 1], last[:, 2])
    cos = np.clip(np.outer(n, n_g) + np.outer(e, e_g) + np.outer(d, d_g), -1.0, 1.0)
    near = np.degrees(np.arccos(cos)) < success.angle_tolerance + spread[:, None] + 1e-3
    k_idx, dir_idx = np.nonzero(near)
    v_axis = grid.axes[0]
    mean_v = windows[k_idx, :, 0].mean(1)
    hits: dict[int, list[int]] = {}
    span = int(np.ceil(success.speed_tolerance / v_axis.step))
    for dv in range(-span, span + 1):
        v_idx = np.rint((mean_v - v_axis.start) / v_axis.step).astype(np.int64) + dv
        valid = (v_idx >= 0) & (v_idx < v_axis.count)
        k, di, vi = k_idx[valid], dir_idx[valid], v_idx[valid]
        if k.size == 0:
            continue
        mi, ci = np.unravel_index(di, mus.shape)
        goals = np.stack([v_axis.values[vi], mu_axis.values[mi], chi_axis.values[ci]], 1)
        win = windows[k]
        speed = np.abs(win[..., 0] - goals[:, None, 0]).mean(1)
        angle = velocity_angle(win[..., 1], win[..., 2], goals[:, None, 1],
                               goals[:, None, 2]).mean(1)
        hit = (speed < success.speed_tolerance) & (angle < success.angle_tolerance)
        keys = np.ravel_multi_index((vi[hit], mi[hit], ci[hit]), grid.shape)
        for key, t in zip(keys.tolist(), ends[k[hit]].tolist(), strict=True):
            hits.setdefault(key, []).append(t)
    return {key: sorted(ts) for key, ts in hits.items()}


def first_hold(ends: list[int], hold: int) -> int | None:
    """The first ``t`` of ascending ``ends`` such that ``t, t + 1, …, t + hold`` all are."""
    run_start, previous = None, None
    for t in ends:
        if previous is None or t != previous + 1:
            run_start = t
        if t - run_start >= hold:
            return run_start
        previous = t
    return None


def reaches(achieved: np.ndarray, success: SuccessRule, grid: GoalGrid, max_length: int,
            hold: int = 0) -> dict[int, int]:
    """Cell -> the end ``t`` of its demonstration from this start: its first reach, which must
    come before ``max_length``. With ``hold`` > 0 only the cells held at the first hold count:
    the first window end at which some cell stays satisfied ``hold`` more steps (play passes
    through other cells on its way there, not aiming at them), and every cell whose own hold
    begins within ``hold`` steps of it."""
    hits = satisfied_windows(achieved, success, grid, max_length + hold)
    first = {k: ts[0] for k, ts in hits.items() if ts[0] < max_length}
    if hold <= 0:
        return first
    held = {k: first_hold(hits[k], hold) for k in first}
    held = {k: t for k, t in held.items() if t is not None}
    if not held:
        return {}
    t_star = min(held.values())
    return {k: first[k] for k, t in held.items() if t <= t_star + hold}


def find_segments(obs: dict[str, np.ndarray], episode: int, card: TaskCard,
                  success: SuccessRule, rule: RelabelRule, crashed: bool = False
                  ) -> tuple[int, list[Segment]]:
    """Every (start, cell) segment of one play episode: (number of starts, segments). With
    ``crashed`` (its last step terminated: a crash or an extreme state) no segment ends on that
    step, where the env would have ended the episode for that reason, not with success."""
    if crashed:
        obs = {k: v[:-1] for k, v in obs.items()}
    achieved = np.asarray(obs[success.achieved_field], np.float64)
    max_length = card.max_episode_steps or len(achieved)
    starts = start_steps(obs, rule, success.window)
    out = []
    for s in starts.tolist():
        turn = float(wrap_degrees(rule.start_heading - achieved[s, rule.heading_axis]))
        piece = turn_heading(achieved[s : s + max_length + rule.hold_steps + 1],
                             rule.heading_axis, turn)
        for key, t in reaches(piece, success, card.grid, max_length, rule.hold_steps).items():
            out.append(Segment(episode, s, s + t, key, turn))
    return len(starts), out


def shortest_per_cell(segments: list[Segment]) -> list[Segment]:
    """One segment per cell: the shortest, the earliest (episode, start) of equals; in cell
    order."""
    best: dict[int, Segment] = {}
    for seg in segments:
        old = best.get(seg.goal_key)
        if old is None or (seg.length, seg.episode, seg.start) < (old.length, old.episode,
                                                                  old.start):
            best[seg.goal_key] = seg
    return [best[k] for k in sorted(best)]


def demonstration(play: Episode, seg: Segment, card: TaskCard, success: SuccessRule,
                  rule: RelabelRule) -> Episode:
    """The segment as an episode toward its cell's centre, turned to the start heading."""
    s, t = seg.start, seg.end
    goal = card.grid.centers(np.array([seg.goal_key]))[0]
    obs = {k: np.array(v[s : t + 2]) for k, v in play.obs.items()}
    for name in (success.achieved_field, card.goal_field):
        column = obs[name]
        column[:, rule.heading_axis] = wrap_degrees(column[:, rule.heading_axis] + seg.turn)
    for angle in rule.turned:
        column = obs[angle.field]
        raw = column[:, angle.index].astype(np.float64) * angle.scale
        column[:, angle.index] = wrap_degrees(raw + seg.turn) / angle.scale
    obs[card.goal_field][:] = goal.astype(obs[card.goal_field].dtype)
    reward = success.reward(obs[success.achieved_field][1:], goal).astype(play.reward.dtype)
    terminated = np.zeros(seg.length, bool)
    terminated[-1] = True
    return Episode(obs=obs, action=np.array(play.action[s : t + 1]), reward=reward,
                   terminated=terminated, truncated=np.zeros(seg.length, bool), success=True,
                   meta={"play_episode": seg.episode, "start_step": s,
                         "heading_turn": round(seg.turn, 6)})


GOAL_DATA_OPS: tuple[str, ...] = ("demos", "rollout", "boost", "relabel")
"""Operations whose versions are goal demonstrations already, which relabel refuses."""


def check_play(version: Version, card: TaskCard, success: SuccessRule,
               rule: RelabelRule) -> None:
    """Refuse a version whose steps lack the achieved and desired goal fields, or the fields
    and indices that the start rule and the turned angles read."""
    fields = version.spec["obs"].get("fields", {})
    for name in (success.achieved_field, card.goal_field):
        if name not in fields:
            raise SchemaMismatch(
                f"the steps of {version.label} have no {name!r} observations (obs.{name}); "
                "relabel needs the achieved goal of every step")
        if tuple(fields[name]["shape"]) != (len(card.grid.axes),):
            raise SchemaMismatch(f"obs.{name} of {version.label} has shape "
                                 f"{tuple(fields[name]['shape'])}, the grid has "
                                 f"{len(card.grid.axes)} axes")
    for name, index in [(b.field, b.index) for b in rule.start] + [(a.field, a.index)
                                                                    for a in rule.turned]:
        shape = tuple(fields[name]["shape"]) if name in fields else None
        if shape is None or (index is None) != (shape == ()) or (
                index is not None and (len(shape) != 1 or not 0 <= index < shape[0])):
            at = "" if index is None else f"[{index}]"
            raise SchemaMismatch(f"the steps of {version.label} have no obs.{name}{at}, which "
                                 f"the task's [relabel] rule reads (shape {shape})")


def relabel(store: StoreCore, play: str | Version, task: str | None = None,
            name: str | None = None, progress=None) -> tuple[Version | None, RelabelReport]:
    """Cut the play version's trajectories into goal demonstrations (module docstring) and
    commit them as a new version with lineage to it. Returns ``(version or None, report)``: None
    when no segment reaches a cell (nothing is written). ``progress(done, total)`` is called
    after each play episode."""
    version = store.get(play)
    task = task or version.task
    if version.task != task:
        raise SchemaMismatch(f"{version.label} is a version of task {version.task!r}, "
                             f"not {task!r}")
    op = (version.manifest.get("op") or {}).get("kind")
    if op in GOAL_DATA_OPS:
        raise InvalidData(f"{version.label} is goal demonstrations (made by {op}), not play "
                          "data; relabel cuts free play (rollout --actor play, or imported "
                          "play) into demonstrations")
    card = load_task(task)
    success = success_rule(card)
    rule = relabel_rule(card)
    if card.grid is None or len(card.grid.axes) != 3:
        raise InvalidData(f"task {task!r} has no (v, mu, chi) goal grid to relabel onto")
    check_play(version, card, success, rule)
    store.check_new_name(name)
    report = RelabelReport(play=version.id)
    segments: list[Segment] = []
    plays = list(version.iter_episodes(columns=[]))
    for i, ep in enumerate(plays):
        starts, found = find_segments(ep.obs, i, card, success, rule,
                                      crashed=bool(ep.terminated[-1]))
        report.starts += starts
        report.play_steps += ep.length
        segments += found
        if progress is not None:
            progress(i + 1, len(plays))
    kept = shortest_per_cell(segments)
    report.play_episodes = len(plays)
    report.play_hours = report.play_steps * rule.step_seconds / 3600
    report.segments, report.demos = len(segments), len(kept)
    report.demos_per_hour = report.demos / report.play_hours if report.play_hours else 0.0
    report.params = {"play": version.id, "play_episodes": report.play_episodes,
                     "play_steps": report.play_steps, "play_hours": report.play_hours,
                     "starts": report.starts, "segments": report.segments,
                     "demos_per_hour": report.demos_per_hour,
                     "rule": card.raw["success"], "start_rule": card.raw["relabel"]["start"],
                     "relabel_rule": {k: v for k, v in card.raw["relabel"].items()
                                      if k != "start"}}  # hold_steps, heading, turned angles
    if not kept:
        return None, report
    episodes = [demonstration(plays[s.episode], s, card, success, rule) for s in kept]
    # the values come from a version already in the store, NaN accepted there or absent
    out = store.ingest(episodes, task=task, op="relabel", params=report.params,
                       parents=[version.id], source=f"relabel:{version.id}", name=name,
                       allow_nan=True)
    return out, report
