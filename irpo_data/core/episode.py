"""One trajectory in memory, as every producer hands it to the store.

Importers (Minari, D4RL), the rollout recorder and tests all build :class:`Episode` objects and
pass them to :meth:`irpo_data.store.Store.ingest`, which validates them, writes one segment and
commits one version.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Obs = np.ndarray | dict[str, np.ndarray]


@dataclass
class Episode:
    """A trajectory of T actions and T + 1 observations.

    ``obs``: (T+1, d) float32, or a dict of such arrays (``observation``, ``achieved_goal``,
    ``desired_goal``) for goal-conditioned tasks, keyed by path (``a/b``, ``t/0``) where the
    source nests them. ``action``: (T, a) float32, or a dict of arrays as ``obs``. A leaf may
    also be integers (a Discrete: (T,)), or strings or bytes as a 1-D object array. ``reward``,
    ``terminated``, ``truncated``: (T,). ``success``: the last step's ``info['is_success']`` where
    the producer has it, else None (the store then uses ``terminated[-1]``). ``goal``: the goal
    when it is not in the observation (a D4RL ``infos/goal``), else None. ``extra``: per-step
    columns (T, ...) kept as they are (a D4RL file's other ``infos/*``, a Minari dataset's
    ``infos`` as ``infos_<key>``, the info after each step). ``info0``: the info of the reset
    (step 0) for each ``infos_<key>`` column, where the source has it (Minari). ``meta``: the
    episode's metadata as the source kept it (Minari: ``seed``, ``options``), JSON-able.
    """

    obs: Obs
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: bool | None = None
    goal: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    info0: dict[str, np.ndarray] | None = None
    meta: dict | None = None

    @property
    def length(self) -> int:
        return int(len(self.reward))
