"""The figures of a set of episodes: success rate, return and length (what ``eval`` prints)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from irpo_data import Episode


def summarise(episodes: Sequence[Episode], tried: int | None = None) -> dict[str, Any]:
    """``success_rate`` (over ``tried`` episodes, default all; None if no episode reports
    ``is_success``), ``failure_rate`` (episodes that terminated without success: a crash, an
    extreme state; None as ``success_rate``), ``return_mean``/``return_std``,
    ``length_mean``/``length_std``, ``episodes``, ``tried``. The rest of ``tried`` ended at the
    time limit or were dropped (a state that stopped being finite)."""
    tried = len(episodes) if tried is None else tried
    returns = [float(np.sum(e.reward, dtype=np.float64)) for e in episodes]
    lengths = [e.length for e in episodes]
    reported = [bool(e.success) for e in episodes if e.success is not None]
    failed = sum(1 for e in episodes
                 if e.success is not None and not e.success and bool(e.terminated[-1]))
    nan = float("nan")
    return {
        "success_rate": float(np.sum(reported)) / tried if reported and tried else None,
        "failure_rate": failed / tried if reported and tried else None,
        "return_mean": float(np.mean(returns)) if returns else nan,
        "return_std": float(np.std(returns)) if returns else nan,
        "length_mean": float(np.mean(lengths)) if lengths else nan,
        "length_std": float(np.std(lengths)) if lengths else nan,
        "episodes": len(episodes),
        "tried": tried,
    }
