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
