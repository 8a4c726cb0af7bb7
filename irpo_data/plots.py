"""PNG plots of a version's goals (matplotlib, Agg; imported only when a plot is asked for)."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from irpo_data.errors import InvalidData

if TYPE_CHECKING:
    from irpo_data.version import Version


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_coverage(version: Version, out: str | Path) -> Path:
    """Covered cells over the grid, shaded by mean demo length (paper Fig. 10): one panel per
    pair of goal axes, each pixel the mean length over the cells behind it; blank = uncovered."""
    card = version.card
    if card is None or card.grid is None:
        raise InvalidData(f"version {version.label} has no goal grid to plot")
    grid = card.grid
    eps = version.episodes()
    keys = eps.column("goal_key").to_numpy()
    lengths = eps.column("length").to_numpy().astype(np.float64)
    idx = np.stack(np.unravel_index(keys, grid.shape), axis=1)
    plt = _pyplot()
    pairs = list(combinations(range(len(grid.axes)), 2))
    fig, axes = plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.2), squeeze=False)
    for ax, (i, j) in zip(axes[0], pairs, strict=True):
        total = np.zeros((grid.shape[i], grid.shape[j]))
        count = np.zeros_like(total)
        np.add.at(total, (idx[:, i], idx[:, j]), lengths)
        np.add.at(count, (idx[:, i], idx[:, j]), 1)
        with np.errstate(invalid="ignore"):
            mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        a_i, a_j = grid.axes[i], grid.axes[j]
        extent = (a_j.low, a_j.high, a_i.low, a_i.high)
        im = ax.imshow(mean, origin="lower", extent=extent, aspect="auto", cmap="viridis_r")
        ax.set_xlabel(a_j.name)
        ax.set_ylabel(a_i.name)
        fig.colorbar(im, ax=ax, label="mean demo length")
    covered = int(np.unique(keys).size)
    fig.suptitle(f"{version.label}: {covered} of {grid.size} cells covered")
    return _save(fig, out)


def plot_difficulty(versions: list[Version], out: str | Path, bins: int = 10) -> Path:
    """Histogram of the versions' goals over goal difficulty (paper Eq. 11, Fig. 3a/3b), with
    the whole grid's histogram ("all goals") for reference."""
    from irpo_data.stats import difficulty_histogram

    hists = [difficulty_histogram(v, bins) for v in versions]
    if any(h is None for h in hists):
        raise InvalidData(f"task {versions[0].task!r} defines no goal difficulty "
                          "(or a version has no goals)")
    edges = np.array(hists[0]["edges"])
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    width = (edges[1] - edges[0]) / (len(versions) + 1)
    for n, (v, h) in enumerate(zip(versions, hists, strict=True)):
        ax.bar(edges[:-1] + (n + 0.5) * width, h["counts"], width=width, align="edge",
               label=v.label)
    ax.set_xlabel("goal difficulty (Eq. 11)")
    ax.set_ylabel("goals in the version")
    grid_ax = ax.twinx()  # the grid's own counts are orders of magnitude larger
    grid_ax.stairs(hists[0]["all_goals"], edges, color="gray", label="all goals (right axis)")
    grid_ax.set_ylabel("cells of the grid")
    lines = ax.get_legend_handles_labels()
    grid_lines = grid_ax.get_legend_handles_labels()
    ax.legend(lines[0] + grid_lines[0], lines[1] + grid_lines[1])
    return _save(fig, out)


def _save(fig, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out
