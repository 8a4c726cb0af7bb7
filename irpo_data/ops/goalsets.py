"""Goal sets named by what a version's demos miss: the cells where rollouts help most.

* ``uncovered:VERSION``: every cell of the task's grid that VERSION has no episode for
  (``uncovered:N:VERSION``: N of them, drawn with the seed);
* ``worst:N:VERSION``: the N covered cells whose demos score lowest by f (the cell's mean f,
  the task card's indicator unless ``f`` is given; ties by cell key).

The paper's §5.6 finds rollouts help most where demos are dense; these sets let one measure
what aiming them at the gaps does instead.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import duckdb
import numpy as np

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.base.sandbox import lock_down, run_apart, run_bounded, shown
from irpo_data.task.card import TaskCard
from irpo_data.task.indicators import f_input, indicator_sql

if TYPE_CHECKING:
    from irpo_data.core.store import StoreCore
    from irpo_data.core.version import Version

PREFIXES = ("uncovered:", "worst:")


def is_goal_set(goals: str) -> bool:
    return isinstance(goals, str) and goals.startswith(PREFIXES)


def goal_set_keys(store: StoreCore, card: TaskCard, goals: str, f: str | None = None,
                  seed: int = 0) -> np.ndarray:
    """The cell keys of ``uncovered:[N:]VERSION`` or ``worst:N:VERSION`` for task ``card``."""
    if goals.startswith("uncovered:"):
        body = goals[len("uncovered:"):]
        count, sep, ref = body.partition(":")
        if not (sep and count.isdigit()):  # a version name or id never holds a ':'
            return uncovered_keys(_version_of(store, card, body))
        if int(count) < 1:
            raise InvalidData(f"bad --goals {goals!r}; uncovered:N:VERSION takes N >= 1")
        keys = uncovered_keys(_version_of(store, card, ref))
        n = min(int(count), keys.size)
        return np.sort(np.random.default_rng(seed).choice(keys, n, replace=False))
    body = goals[len("worst:"):]
    count, sep, ref = body.partition(":")
    try:
        n = int(count)
    except ValueError:
        n = 0
    if not sep or n < 1:
        raise InvalidData(f"bad --goals {goals!r}; worst:N:VERSION takes N >= 1")
    return worst_keys(_version_of(store, card, ref), n, f)


def _version_of(store: StoreCore, card: TaskCard, ref: str) -> Version:
    v = store.get(ref)
    if v.task != card.name:
        raise SchemaMismatch(f"{ref} is a version of task {v.task!r}, not {card.name!r}")
    if card.grid is None or v.manifest.get("grid") is None:
        raise InvalidData(f"task {card.name!r} has no goal grid: its goals have no cells")
    axes = [[a.name, a.start, a.step, a.count] for a in card.grid.axes]
    if v.manifest["grid"].get("axes") != axes:
        raise SchemaMismatch(f"{ref} was keyed on another goal grid than task {card.name!r}'s")
    return v


def uncovered_keys(version: Version) -> np.ndarray:
    """Every cell of the version's grid it has no episode for, in key order."""
    size = int(version.manifest["grid"]["size"])
    covered = version.episodes().column("goal_key").drop_null().to_numpy()
    return np.setdiff1d(np.arange(size, dtype=np.int64), covered)


def worst_keys(version: Version, n: int, f: str | None = None) -> np.ndarray:
    """The ``n`` covered cells with the lowest mean f over their episodes (fewer when fewer are
    covered), in key order."""
    card = version.card
    f = f or (card.default_f if card else "neg_length")
    query = (f"SELECT goal_key FROM (SELECT goal_key, avg(CAST({indicator_sql(f)} AS DOUBLE)) "
             f"AS f FROM {f_input('eps')} WHERE goal_key IS NOT NULL GROUP BY goal_key) "
             f"ORDER BY f, goal_key LIMIT {int(n)}")
    episodes = version.episodes().drop_columns(["final_obs"])

    def job(_warn) -> list:
        con = duckdb.connect(":memory:")
        try:
            con.register("eps", episodes)
            lock_down(con, readable=[])
            return run_bounded(con, lambda: con.execute(query).fetchall(),
                               what=f"indicator {shown(f)}")
        except duckdb.Error as e:
            raise InvalidData(f"indicator {shown(f)} failed: {str(e).splitlines()[0]}") from None
        finally:
            con.close()

    rows = run_apart(job, what=f"indicator {shown(f)}")  # planning too is bounded in time
    return np.sort(np.array([r[0] for r in rows], dtype=np.int64))
