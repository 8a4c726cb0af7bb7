"""plot curves: one panel per quantity that some curve records."""

from __future__ import annotations

import pytest

pytest.importorskip("matplotlib")


def test_a_quantity_no_curve_records_gets_no_panel(tmp_path):
    from PIL import Image

    from irpo_data.views.plots import CURVE_PANELS, plot_curves

    fields = [name for name, _ in CURVE_PANELS]
    every = [{"timesteps": t, **{f: 0.1 * t for f in fields}} for t in (1, 2, 3)]
    older = [{k: v for k, v in p.items() if k != "failure_rate"} for p in every]
    sizes = [Image.open(plot_curves({"pi": (points, 2)}, tmp_path / f"{i}.png")).size
             for i, points in enumerate((every, older))]
    assert len(fields) == 10  # 4 rows of 3 panels with every quantity, 3 rows without one
    assert sizes[0][0] == sizes[1][0] and sizes[1][1] < sizes[0][1]


def _kept_limits(monkeypatch, module) -> list[list[tuple[float, float]]]:
    """The y limits of every axis of each figure ``module`` saves (the figure is not written)."""
    import matplotlib.pyplot as plt

    seen: list[list[tuple[float, float]]] = []

    def keep(fig, out, layout=True):
        seen.append([tuple(ax.get_ylim()) for ax in fig.axes if ax.axison])
        plt.close(fig)
        return out

    monkeypatch.setattr(module, "_save", keep)
    return seen


def test_the_reports_return_and_length_axes_reach_zero(monkeypatch, tmp_path):
    """A 2-step change (46.5 → 44.5 steps, −46 → −44) on axes from 0, not on axes spanning 2
    units, where it would fill the panel; success spans [0, 1]."""
    from irpo_data.views import report_figures
    from irpo_data.views.plots import RATE_LIMITS

    seen = _kept_limits(monkeypatch, report_figures)
    records = [{"iteration": k, "bc_success": 0.5, "ppo_success": 0.55, "bc_return": -46.0,
                "ppo_return": -44.0 - k, "bc_length": 46.5, "ppo_length": 44.5 + k}
               for k in (1, 2)]
    report_figures.plot_policies(records, tmp_path / "policies.png")
    success, returns, lengths = seen[-1]
    assert success == RATE_LIMITS
    assert returns[1] == 0 and returns[0] <= -46
    assert lengths[0] == 0 and lengths[1] >= 46.5
    report_figures.plot_boost_returns([(1, [4500.0, 4510.0], [4502.0, 4512.0])],
                                      tmp_path / "boost.png")
    assert seen[-1][0][0] == 0 and seen[-1][0][1] >= 4512
    one_cell = [{"iteration": k, "measure": "return", "demo_return_mean": -44.0 + k,
                 "demo_return_std": 0.5, "demo_length_mean": 45.0 - k, "demo_length_std": 1.0}
                for k in (0, 1)]
    report_figures.plot_demos(one_cell, tmp_path / "demos.png")
    (ret_low, ret_high), (len_low, _) = seen[-1]
    assert ret_high == 0 and ret_low < -44 and len_low == 0


def test_plot_curves_axes_from_zero_rates_whole_and_entropy_its_own(monkeypatch, tmp_path):
    from irpo_data.views import plots

    seen = _kept_limits(monkeypatch, plots)
    points = [{"timesteps": t, "success_rate": 0.50 + 0.01 * i, "return_mean": -46.0 + i,
               "length_mean": 46.5 - i, "entropy": 6.6 + 0.05 * i}
              for i, t in enumerate((2048, 4096, 6144))]
    plots.plot_curves({"pi": (points, 4096)}, tmp_path / "curves.png")
    success, returns, lengths, entropy = seen[-1]
    assert success == plots.RATE_LIMITS
    assert returns[1] == 0 and lengths[0] == 0
    assert 6.0 < entropy[0] < 6.6 and entropy[1] < 7.0  # no baseline: the data's own range


def test_plot_returns_reaches_zero(monkeypatch, store, tmp_path):
    from irpo_data.views import plots
    from tests.factories import reach_version

    seen = _kept_limits(monkeypatch, plots)
    v = reach_version(store, [(3, 44), (9, 46), (12, 45)])
    plots.plot_returns([v], tmp_path / "returns.png")
    assert seen[-1][0][1] >= 0 and seen[-1][0][0] < 0
