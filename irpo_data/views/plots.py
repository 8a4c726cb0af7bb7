"""PNG plots of a version's goals and of policies' learning curves (matplotlib, Agg; imported
only when a plot is asked for)."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from irpo_data.base.errors import InvalidData

if TYPE_CHECKING:
    from irpo_data.core.version import Version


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
        raise InvalidData(f"version {version.label} has no goal grid to plot: its task has one "
                          "cell (`irpo-data plot returns` draws its episodes' returns)")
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


def plot_returns(versions: list[Version], out: str | Path) -> Path:
    """The episodes' returns of each version side by side: every episode a dot, a box over its
    quartiles and the mean marked and printed. The figure of a task measured by its return (one
    cell: nothing to cover), and of any other task's returns."""
    if not versions:
        raise InvalidData("plot returns needs at least one version")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(4.5, 1.6 * len(versions) + 2.5), 4.4))
    rng = np.random.default_rng(0)  # the dots' jitter: the same figure every time
    labels = []
    for x, version in enumerate(versions):
        returns = version.episodes().column("return").to_numpy().astype(np.float64)
        labels.append(f"{version.label}\n({returns.size} episodes)")
        if returns.size == 0:
            continue
        ax.boxplot([returns], positions=[x], widths=0.5, showfliers=False,
                   medianprops={"color": "#4878a8"})
        ax.plot(x + rng.uniform(-0.18, 0.18, returns.size), returns, "o", ms=3, alpha=0.6,
                color="#e8702a")
        mean = float(returns.mean())
        ax.plot([x - 0.3, x + 0.3], [mean, mean], color="black", lw=2)
        ax.annotate(f"mean {mean:.1f}", (x + 0.32, mean), fontsize=9, va="center")
    ax.set_xticks(range(len(versions)), labels)
    ax.set_xlim(-0.6, len(versions) - 0.1)
    ax.set(ylabel="episode return", title="Episode returns (box: quartiles; bar: the mean)")
    from_zero(ax)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out)


def plot_difficulty(versions: list[Version], out: str | Path, bins: int = 10) -> Path:
    """Histogram of the versions' goals over goal difficulty (paper Eq. 11, Fig. 3a/3b), with
    the whole grid's histogram ("all goals") for reference."""
    path = difficulty_chart([(v.label, v) for v in versions], out, bins, size=(7, 4.2),
                            title="Goal difficulty of the versions' demos (paper Fig. 3)")
    if path is None:
        raise InvalidData(f"task {versions[0].task!r} defines no goal difficulty "
                          "(or a version has no goals)")
    return path


def difficulty_chart(versions: list[tuple[str, Version]], out: str | Path, bins: int = 10, *,
                     size: tuple[float, float], title: str) -> Path | None:
    """Each labelled version's goals over goal difficulty (paper Eq. 11, Fig. 3a/3b), side by
    side, the grid's own histogram ("all goals") on the right axis; None where the task
    defines no difficulty (or a version has no goals)."""
    from irpo_data.ops.stats import difficulty_histogram

    hists = [difficulty_histogram(v, bins) for _, v in versions]
    if not hists or any(h is None for h in hists):
        return None
    edges = np.array(hists[0]["edges"])
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=size)
    width = (edges[1] - edges[0]) / (len(versions) + 1)
    for n, ((label, _), h) in enumerate(zip(versions, hists, strict=True)):
        ax.bar(edges[:-1] + (n + 0.5) * width, h["counts"], width=width, align="edge",
               label=label)
    ax.set_xlabel("goal difficulty d(g) (unitless: higher is farther from the start)")
    ax.set_ylabel("goals with a demo (count)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(title)
    grid_ax = ax.twinx()  # the grid's own counts are orders of magnitude larger
    grid_ax.stairs(hists[0]["all_goals"], edges, color="gray", label="all goals (right axis)")
    grid_ax.set_ylabel("cells of the grid (count)")
    lines = ax.get_legend_handles_labels()
    grid_lines = grid_ax.get_legend_handles_labels()
    ax.legend(lines[0] + grid_lines[0], lines[1] + grid_lines[1], loc="upper left")
    return _save(fig, out)


CURVE_PANELS: tuple[tuple[str, str], ...] = (
    ("success_rate", "success rate"), ("return_mean", "mean return"),
    ("failure_rate", "failure rate (ended without success)"),
    ("length_mean", "mean episode length (steps)"), ("sigma_median", "median σ of π"),
    ("mu_abs_mean", "mean |μ| of π"), ("kl_to_ref", "KL(π_ref ‖ π) per dimension (nats)"),
    ("kl_coef", "λ in effect"), ("entropy", "entropy of π (nats)"),
    ("explained_variance", "explained variance of V(s)"))
"""The learning-curve quantities ``plot curves`` draws, one panel each (checkpoint scores of
deterministic episodes; σ, |μ|, KL and entropy on a fixed set of probe states)."""

REPORT_CURVE_PANELS: tuple[tuple[str, str], ...] = (
    ("success_rate", "success rate"), ("return_mean", "mean return"),
    ("kl_to_ref", "KL(π_ref ‖ π) per dimension (nats)"), ("sigma_median", "median σ of π"))
"""The four a report draws for every π_k*."""


def learning_curve(label: str, card: dict) -> list[dict]:
    """The checkpoint points of a PPO policy's card (``selection.curve``); refuses, in one line,
    a policy that has none (BC, or PPO trained without checkpoint selection)."""
    selection = card.get("selection") or {}
    curve = selection.get("curve") if isinstance(selection, dict) else None
    if not isinstance(curve, list) or not curve or not all(isinstance(p, dict) for p in curve):
        why = ("a BC policy" if card.get("algo") == "bc" else
               "trained without checkpoint selection (train ppo --select-every N records one)")
        raise InvalidData(f"policy {label} has no learning curve: {why}")
    return curve


def selection_curve(label: str, card: dict) -> tuple[list[dict], int | None]:
    """A PPO policy's checkpoint points (:func:`learning_curve`) and the env step that selection
    kept (None where the card does not say): one entry of :func:`plot_curves`."""
    return learning_curve(label, card), (card.get("selection") or {}).get("chosen_timesteps")


def plot_curves(curves: dict[str, tuple[list[dict], int | None]], out: str | Path,
                panels: tuple[tuple[str, str], ...] = CURVE_PANELS, columns: int = 3) -> Path:
    """One panel per quantity of ``panels`` (:data:`CURVE_PANELS`) that some curve records, env
    steps on x, one line per policy (``curves``: label → (points, the env step that selection
    chose, ringed)); each y axis as :func:`scale_axis` sets it."""
    from matplotlib.lines import Line2D

    plt = _pyplot()
    drawn = tuple(panel for panel in panels if any(
        _number(p.get(panel[0])) for points, _ in curves.values() for p in points))
    panels = drawn or panels[:1]  # a quantity no curve records (an older card) is left out
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.5 * rows + 0.8),
                             squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (field_name, title) in zip(axes.flat, panels, strict=False):
        for label, (points, chosen) in curves.items():
            xy = [(p.get("timesteps"), p.get(field_name)) for p in points]
            xy = [(x, y) for x, y in xy if _number(x) and _number(y)]
            if not xy:
                continue
            xs, ys = zip(*xy, strict=True)
            (line,) = ax.plot(xs, ys, marker=".", label=label)
            if chosen in xs:
                ax.plot([chosen], [ys[xs.index(chosen)]], "o", ms=9, mfc="none",
                        color=line.get_color())
        scale_axis(ax, field_name)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylabel(title)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        ax.grid(alpha=0.3)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        handles.append(Line2D([], [], marker="o", ms=9, mfc="none", color="black", ls="none"))
        labels.append("checkpoint selection kept")
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5))
    fig.suptitle("PPO learning curves (circle: the checkpoint selection kept)")
    fig.tight_layout(rect=(0, 0.6 / (3.5 * rows + 0.8), 1, 0.97))
    return _save(fig, out, layout=False)


RATE_LIMITS = (-0.03, 1.05)
"""The y range of a rate (success, failure): the whole of [0, 1], a little room at both ends."""

FROM_ZERO = frozenset({"return_mean", "length_mean", "sigma_median", "mu_abs_mean",
                       "kl_to_ref", "kl_coef"})
"""Curve quantities whose axis reaches 0: lengths, returns and sizes (σ, |μ|, KL, λ)."""


def from_zero(ax) -> None:
    """Stretch ``ax``'s y axis to reach 0: lengths and sizes from their baseline, a return to
    0 (the best of a task that charges each step, the origin of the others). Autoscaled, a
    change of 2 steps on 45 fills the axis and reads as a collapse or a leap; from 0 it reads
    as what it is. Call it after the last plot of the axis."""
    low, high = ax.get_ylim()
    ax.set_ylim(min(low, 0.0), max(high, 0.0))


def scale_axis(ax, quantity: str) -> None:
    """The y range a quantity's axis shows: a rate's whole [0, 1], from 0 for
    :data:`FROM_ZERO`, the data's own range for the rest (entropy, explained variance:
    quantities with no baseline of their own)."""
    if quantity in ("success_rate", "failure_rate"):
        ax.set_ylim(*RATE_LIMITS)
    elif quantity in FROM_ZERO:
        from_zero(ax)


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)


def _save(fig, out: str | Path, layout: bool = True) -> Path:
    """``fig`` as a PNG at ``out``, through the one writer of every output
    (:func:`irpo_data.base.outputs.write_file`: whole or not at all, never through a link)."""
    import matplotlib.pyplot as plt

    from irpo_data.base.outputs import write_file

    out = Path(out)
    try:
        if layout:
            fig.tight_layout()
        write_file(out, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), "plot")
    finally:
        plt.close(fig)
    return out


def plot_policy_curves(store, policies: list[str], out: str | Path) -> Path:
    """``plot curves``: the learning curves of stored PPO policies (names, ids or prefixes)
    side by side (:func:`plot_curves`); a policy without a curve is refused before drawing."""
    target = store.refuse_inside(out, "plot")
    curves: dict[str, tuple[list[dict], int | None]] = {}
    for ref in policies:
        record = store.policies.get(ref)
        label = record.name or record.id[:12]
        curves[label] = selection_curve(label, record.card)
    return plot_curves(curves, target)
