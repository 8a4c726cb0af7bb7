"""Trainers, rollouts and the IRPO cycle on irpo_data's versions.

``irpo_train.load_policy(ref, store=...)`` loads a stored policy that acts on the env's own
observations (:mod:`irpo_train.report.export`).
"""

from __future__ import annotations

from typing import Any


def load_policy(ref: Any, store: Any = None, device: str = "cpu"):
    """A stored policy, ready to act (:func:`irpo_train.report.export.load_policy`)."""
    from irpo_train.report.export import load_policy as load

    return load(ref, store, device)
