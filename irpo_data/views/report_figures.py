"""The figures of a cycle's report, drawn from plain records (matplotlib, Agg; imported only
when a report is drawn): demonstrations and policies per iteration, coverage of the goal grid,
goal difficulty, demo length per cell across a boost.

Every function takes the figures' data and a PNG path, and returns the path. Iterations are
integers on every axis that shows them; rates span [0, 1], and lengths, counts and returns reach
0 (:func:`irpo_data.views.plots.from_zero`).
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from irpo_data.views.plots import RATE_LIMITS, _pyplot, _save, from_zero

if TYPE_CHECKING:
    from irpo_data.core.version import Version
    from irpo_data.task.card import GoalGrid

BC_STYLE = {"marker": "o", "ms": 11, "mfc": "none", "mew": 1.6, "color": "#4878a8",
            "label": "π_k^0 (BC)"}
PPO_STYLE = {"marker": "s", "ms": 5, "color": "#e8702a", "ls": "--", "label": "π_k* (KL-PPO)"}
COVERAGE_COLOURS = ("#f2f2f2", "#4878a8", "#e8702a")
"""Coverage map: no demo, a demo already in D_{k-1}, a demo new in D_k."""


def _integer_iterations(ax, ks: list[int]) -> None:
    """Ticks at the iterations themselves, never between them."""
    ax.set_xticks(ks)
    ax.set_xlim(min(ks) - 0.5, max(ks) + 0.5)
    ax.set_xlabel("iteration k")


def by_return(records: list[dict[str, Any]]) -> bool:
    """Whether the records are of a task measured by its return (``measure``: one cell, no
    success rule), whose figures then show returns, not coverage or success."""
    return bool(records) and all(r.get("measure") == "return" for r in records)


def plot_demos(records: list[dict[str, Any]], out: str | Path) -> Path:
    """D_k by iteration: demo length (mean ± std, steps) and cells of the grid with a demo and
    with a successful demo (counts on an axis from 0, so a constant coverage reads flat); for a
    task measured by its return, the demos' return (mean ± std) beside their length."""
    plt = _pyplot()
    ks = [r["iteration"] for r in records]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if by_return(records):
        a.errorbar(ks, [r["demo_return_mean"] for r in records],
                   yerr=[r["demo_return_std"] for r in records], marker="o", capsize=4)
        a.set(ylabel="demo return (mean ± std)", title="Demo return of D_k")
        from_zero(a)
        b.errorbar(ks, [r["demo_length_mean"] for r in records],
                   yerr=[r["demo_length_std"] for r in records], marker="o", capsize=4)
        b.set(ylabel="demo length (steps, mean ± std)", title="Demo length of D_k")
        b.set_ylim(bottom=0)
        for ax in (a, b):
            ax.grid(alpha=0.3)
            _integer_iterations(ax, ks)
        return _save(fig, out)
    a.errorbar(ks, [r["demo_length_mean"] for r in records],
               yerr=[r["demo_length_std"] for r in records], marker="o", capsize=4)
    a.set(ylabel="demo length (steps, mean ± std)", title="Demo length of D_k")
    a.set_ylim(bottom=0)
    _integer_iterations(a, ks)
    covered = [r["goals_covered"] for r in records]
    succeeded = [r.get("goals_succeeded") for r in records]
    b.plot(ks, covered, marker="o", ms=11, mfc="none", mew=1.6, label="cells with a demo")
    if all(s is not None for s in succeeded):
        b.plot(ks, succeeded, marker="s", linestyle="--", label="cells with a successful demo")
    cells = records[0].get("goal_cells")
    top = max([*covered, *(s or 0 for s in succeeded), 1])
    b.set_ylim(0, top * 1.15)
    b.yaxis.get_major_locator().set_params(integer=True)
    b.set(ylabel="goal cells (count)",
          title="Coverage of D_k" + (f" (grid: {cells} cells)" if cells else ""))
    _integer_iterations(b, ks)
    b.legend(loc="lower right")
    return _save(fig, out)


def plot_policies(records: list[dict[str, Any]], out: str | Path) -> Path:
    """π_k^0 and π_k* by iteration: success rate (not on a task measured by its return), mean
    return and mean episode length (both on axes from 0); an iteration whose π_k* is below its
    π_k^0 (the record's ``ppo_below_bc``, a verdict the training layer gives) is ringed in
    red."""
    plt = _pyplot()
    pol = [r for r in records if r["iteration"] and r["iteration"] > 0]
    ks = [r["iteration"] for r in pol]
    panels = (("success", "success rate (fraction of goals)", "Success"),
              ("return", "mean return", "Return"),
              ("length", "mean episode length (steps)", "Episode length"))
    if by_return(records):  # no success to draw
        panels = panels[1:]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.77 * len(panels), 3.8))
    for ax, (field_name, ylabel, title) in zip(axes, panels, strict=True):
        for label, style in (("bc", BC_STYLE), ("ppo", PPO_STYLE)):
            ys = [r.get(f"{label}_{field_name}") for r in pol]
            ax.plot(ks, [np.nan if y is None else y for y in ys], **style)
        below = [r for r in pol if r.get("ppo_below_bc")]
        if below:
            ax.plot([r["iteration"] for r in below],
                    [r.get(f"ppo_{field_name}") for r in below], "o", ms=14, mfc="none",
                    mec="red", mew=2, ls="none", label="π_k* below π_k^0")
        if field_name == "success":
            ax.set_ylim(*RATE_LIMITS)
        else:  # a return and a length from 0: a 2-step change on 45 reads as that
            from_zero(ax)
        ax.set(ylabel=ylabel, title=f"{title} of π_k^0 and π_k*")
        ax.grid(alpha=0.3)
        if ks:
            _integer_iterations(ax, ks)
    axes[0].legend(loc="best")
    return _save(fig, out)


def _projection(grid: GoalGrid, keys: np.ndarray, i: int, j: int) -> np.ndarray:
    """Whether any cell behind each (axis i, axis j) pixel is among ``keys``."""
    out = np.zeros((grid.shape[i], grid.shape[j]), dtype=bool)
    if keys.size:
        idx = np.unravel_index(keys, grid.shape)
        out[idx[i], idx[j]] = True
    return out


def plot_coverage_by_iteration(grid: GoalGrid, cells: list[tuple[str, np.ndarray]],
                               out: str | Path) -> Path:
    """The goal grid as a map, one row per D_k (``cells``: label → its goal keys), one panel
    per pair of goal axes (each pixel: the cells behind it); cells new in D_k (not in the row
    before) in another colour."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    plt = _pyplot()
    pairs = list(combinations(range(len(grid.axes)), 2)) or [(0, 0)]
    rows = len(cells)
    fig, axes = plt.subplots(rows, len(pairs), figsize=(3.6 * len(pairs) + 0.6, 3.2 * rows + 0.6),
                             squeeze=False)
    cmap = ListedColormap(COVERAGE_COLOURS)
    before = np.array([], dtype=np.int64)
    for row, (label, keys) in enumerate(cells):
        keys = np.unique(np.asarray(keys, dtype=np.int64))
        new = np.setdiff1d(keys, before) if row else np.array([], dtype=np.int64)
        for ax, (i, j) in zip(axes[row], pairs, strict=True):
            if i == j:  # a grid of one axis: a strip
                state = _strip(grid, keys, new)
                extent = (grid.axes[0].low, grid.axes[0].high, 0, 1)
                ax.set_yticks([])
            else:
                state = np.where(_projection(grid, new, i, j), 2,
                                 _projection(grid, keys, i, j).astype(int))
                extent = (grid.axes[j].low, grid.axes[j].high, grid.axes[i].low,
                          grid.axes[i].high)
                ax.set_ylabel(f"goal {grid.axes[i].name}")
            ax.imshow(state, origin="lower", extent=extent, aspect="auto", cmap=cmap, vmin=0,
                      vmax=2, interpolation="nearest")
            ax.set_xlabel(f"goal {grid.axes[j].name}")
        extra = f", {new.size} new" if row else ""
        axes[row][0].set_title(f"{label}: {keys.size} of {grid.size} cells{extra}",
                               loc="left", fontsize=11)
        before = keys
    handles = [Patch(color=c, label=t) for c, t in zip(
        COVERAGE_COLOURS, ("no demo", "demo (already in D_{k-1})", "demo new in D_k"),
        strict=True)]
    fig.legend(handles=handles, loc="lower center", ncol=3)
    fig.suptitle("Goal cells with a demo, per iteration (projections of the grid)")
    fig.tight_layout(rect=(0, 0.45 / (3.2 * rows + 0.6), 1, 1 - 0.35 / (3.2 * rows + 0.6)))
    return _save(fig, out, layout=False)


def _strip(grid: GoalGrid, keys: np.ndarray, new: np.ndarray) -> np.ndarray:
    state = np.zeros((1, grid.size), dtype=int)
    state[0, keys] = 1
    state[0, new] = 2
    return state


def cell_lengths(version: Version) -> dict[int, float]:
    """Mean demo length of each goal cell of ``version`` (goal key → steps)."""
    eps = version.episodes()
    keys = eps.column("goal_key").to_numpy(zero_copy_only=False)
    lengths = eps.column("length").to_numpy().astype(np.float64)
    out: dict[int, list[float]] = {}
    for k, n in zip(keys, lengths, strict=True):
        if k is not None and not (isinstance(k, float) and np.isnan(k)):
            out.setdefault(int(k), []).append(float(n))
    return {k: float(np.mean(v)) for k, v in out.items()}


def plot_boost_lengths(boosts: list[tuple[int, dict[int, float], dict[int, float]]],
                       out: str | Path) -> Path | None:
    """Demo length per cell before (D_{k-1}, x) and after (D_k, y) each boost (``boosts``:
    k, lengths before, lengths after): a point per cell in both, below the diagonal where
    the boost made it shorter; cells added by the boost are counted in the title."""
    if not boosts:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(boosts), figsize=(min(4.2 * len(boosts), 10.8) + 0.5, 4.4),
                             squeeze=False)
    for ax, (k, before, after) in zip(axes[0], boosts, strict=True):
        shared = sorted(set(before) & set(after))
        xs = np.array([before[c] for c in shared])
        ys = np.array([after[c] for c in shared])
        shorter = ys < xs
        ax.plot(xs[~shorter], ys[~shorter], "o", color="#9a9a9a", ms=4, label="unchanged")
        ax.plot(xs[shorter], ys[shorter], "o", color="#e8702a", ms=4, label="shorter")
        top = max([*xs, *ys, 1.0]) * 1.05
        ax.plot([0, top], [0, top], "--", color="black", lw=0.8, label="same length")
        ax.set(xlim=(0, top), ylim=(0, top), xlabel=f"mean demo length in D_{k - 1} (steps)",
               ylabel=f"mean demo length in D_{k} (steps)")
        added = len(set(after) - set(before))
        ax.set_title(f"Boost {k}: {int(shorter.sum())} of {len(shared)} cells shorter, "
                     f"{added} added", fontsize=10)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0][0].legend(loc="upper left", fontsize=8)
    fig.suptitle("Demo length per goal cell before and after each boost")
    return _save(fig, out)


def plot_boost_returns(boosts: list[tuple[int, np.ndarray, np.ndarray]], out: str | Path
                       ) -> Path | None:
    """The episode returns of D_{k-1} and D_k side by side for each boost (``boosts``: k,
    returns before, returns after) on a task measured by its return, whose one cell makes a
    per-cell view a single point: every episode a dot, the means marked and in the title."""
    if not boosts:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(boosts), figsize=(min(4.2 * len(boosts), 10.8) + 1.5, 4.4),
                             squeeze=False)
    rng = np.random.default_rng(0)  # the dots' jitter: the same figure every time
    for ax, (k, before, after) in zip(axes[0], boosts, strict=True):
        means = []
        for x, values, colour in ((0, before, "#9a9a9a"), (1, after, "#e8702a")):
            values = np.asarray(values, dtype=np.float64)
            ax.plot(x + rng.uniform(-0.18, 0.18, values.size), values, "o", ms=3.5,
                    color=colour, alpha=0.7)
            mean = float(values.mean()) if values.size else float("nan")
            means.append(mean)
            ax.plot([x - 0.3, x + 0.3], [mean, mean], color="black", lw=2)
        ax.set_xticks([0, 1], [f"D_{k - 1} ({len(before)})", f"D_{k} ({len(after)})"])
        ax.set_xlim(-0.6, 1.6)
        ax.set(ylabel="episode return")
        from_zero(ax)
        ax.set_title(f"Boost {k}: mean return {means[0]:.1f} → {means[1]:.1f}", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Episode returns before and after each boost\n(bar: the mean; in brackets: "
                 "episodes)", fontsize=11)
    return _save(fig, out)
