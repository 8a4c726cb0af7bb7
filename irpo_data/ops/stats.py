"""Demo-quality figures of a version (paper Tables 3 and 4) and cell-by-cell diffs."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import duckdb
import numpy as np
import pyarrow as pa

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.base.sandbox import lock_down, run_apart, run_bounded, shown
from irpo_data.task.indicators import f_input, indicator_sql
from irpo_data.task.rules import defines_success

if TYPE_CHECKING:
    from irpo_data.core.version import Version

DIFFICULTY_BINS = 10


def stats(version: Version) -> dict[str, Any]:
    """Quantity, length/return/smoothness mean ± std (and the return's range), the success rate
    where the task defines success, goal coverage where it has goal cells (cells with any demo:
    ``goals_covered``, ``coverage``; cells with a successful one: ``goals_succeeded``,
    ``coverage_successful``) and, where the task defines it, a histogram of goal difficulty
    (paper Eq. 11). A task of one cell without a success rule (f the return) has neither: its
    figures are the return's and the length's."""
    eps = version.episodes()
    length = eps.column("length").to_numpy().astype(np.float64)
    ret = eps.column("return").to_numpy()
    smooth = eps.column("smoothness").to_numpy()
    card = version.card
    out: dict[str, Any] = {
        "version": version.id,
        "name": version.name,
        "task": version.task,
        "episodes": int(eps.num_rows),
        "steps": int(length.sum()),
        "length_mean": float(length.mean()),
        "length_std": float(length.std()),
        "return_mean": float(ret.mean()),
        "return_std": float(ret.std()),
        "return_min": float(ret.min()) if ret.size else float("nan"),
        "return_max": float(ret.max()) if ret.size else float("nan"),
        "smoothness_mean": float(smooth.mean()),
        "smoothness_std": float(smooth.std()),
    }
    if defines_success(card):
        out["success_rate"] = float(np.mean(eps.column("success").to_numpy(
            zero_copy_only=False)))
    if card is None or card.grid is not None:  # goal cells (a version without a card: its keys)
        keys = eps.column("goal_key").drop_null().to_numpy()
        cells = card.grid.size if card is not None else None
        out |= {"goals_covered": int(np.unique(keys).size),
                "goals_succeeded": _cells_with_success(eps), "goal_cells": cells}
        out["coverage"] = out["goals_covered"] / cells if cells else None
        out["coverage_successful"] = out["goals_succeeded"] / cells if cells else None
    op = version.manifest["op"]
    if op.get("kind") == "relabel":  # play data turned into demos: how much play gave how many
        params = op.get("params", {})
        out["play_hours"] = params.get("play_hours")
        out["demos_per_hour_of_play"] = params.get("demos_per_hour")
    hist = difficulty_histogram(version)
    if hist is not None:
        out["difficulty_histogram"] = hist
    return out


def _cells_with_success(eps) -> int:
    """Cells with at least one successful demo (``goals_covered`` counts any demo): the goal
    keys of the successful episodes, counted as ``goals_covered`` counts all of them."""
    import pyarrow.compute as pc

    keys = eps.filter(pc.fill_null(eps.column("success"), False)).column("goal_key")
    return int(np.unique(keys.drop_null().to_numpy()).size)


def difficulty_histogram(version: Version, bins: int = DIFFICULTY_BINS) -> dict[str, list] | None:
    """Counts of the version's goals per difficulty bin, with the grid's own counts beside them
    (the paper's Fig. 3a "all goals"); bin edges over the grid's range of difficulty."""
    card = version.card
    if card is None or card.grid is None or card.difficulty_x0 is None:
        return None
    keys = version.episodes().column("goal_key").drop_null().to_numpy()
    if keys.size == 0:
        return None
    all_d = card.difficulty(card.grid.centers())
    edges = np.linspace(all_d.min(), all_d.max(), bins + 1)
    mine = card.difficulty(card.grid.centers(keys))
    return {
        "edges": edges.tolist(),
        "counts": np.histogram(mine, edges)[0].tolist(),
        "all_goals": np.histogram(all_d, edges)[0].tolist(),
    }


DIFF_CELLS_SQL = """
WITH a AS (SELECT goal_key, list(episode_uid ORDER BY episode_uid) AS uids, count(*) AS n,
                  avg({f}) AS f
           FROM {a} GROUP BY goal_key),
     b AS (SELECT goal_key, list(episode_uid ORDER BY episode_uid) AS uids, count(*) AS n,
                  avg({f}) AS f
           FROM {b} GROUP BY goal_key)
SELECT coalesce(a.goal_key, b.goal_key) AS goal_key,
       CASE WHEN a.n IS NULL THEN 'added' WHEN b.n IS NULL THEN 'removed'
            WHEN a.uids = b.uids THEN 'kept' ELSE 'replaced' END AS change,
       coalesce(a.n, 0) AS episodes_a, coalesce(b.n, 0) AS episodes_b, a.f AS f_a, b.f AS f_b
FROM a FULL OUTER JOIN b ON a.goal_key IS NOT DISTINCT FROM b.goal_key
ORDER BY goal_key NULLS FIRST
"""

DIFF_EPISODES_SQL = """
SELECT (SELECT count(DISTINCT episode_uid) FROM b_episodes
        WHERE episode_uid NOT IN (SELECT episode_uid FROM a_episodes)) AS added,
       (SELECT count(DISTINCT episode_uid) FROM a_episodes
        WHERE episode_uid NOT IN (SELECT episode_uid FROM b_episodes)) AS removed,
       (SELECT count(DISTINCT episode_uid) FROM a_episodes
        WHERE episode_uid IN (SELECT episode_uid FROM b_episodes)) AS kept
"""


def diff_cells(a: Version, b: Version, f: str | None = None) -> pa.Table:
    """One row per goal cell of either version (one cell, ``goal_key`` null, for a task
    without a grid): ``change`` (added: only in b, removed: only in a, kept: the same episodes,
    replaced: other episodes), the episodes of each side there and the mean of f over them."""
    return _on_both(a, b, f, _cells)


def _cells(con: duckdb.DuckDBPyConnection, f: str) -> pa.Table:
    query = DIFF_CELLS_SQL.format(f=indicator_sql(f), a=f_input("a_episodes"),
                                  b=f_input("b_episodes"))
    return run_bounded(con, lambda: con.sql(query).to_arrow_table(), what=f"indicator {shown(f)}")


def diff(a: Version, b: Version, f: str | None = None) -> dict[str, Any]:
    """Compare two versions, in cells and in episodes, each count named by its unit: cells
    added (only in b), removed (only in a), replaced (in both, other episodes) and kept (the
    same episodes); episodes added (in b only), removed (in a only) and kept (in both, by
    ``episode_uid``); the mean of f over the shared cells before and after, and over each whole
    version. :func:`diff_cells` lists the cells."""
    out: dict[str, Any] = {"a": a.id, "b": b.id}
    cells, (added, removed, kept), means, out["f"] = _on_both(a, b, f, _figures)
    shared = [c for c in cells if c["change"] in ("kept", "replaced")]
    for change in ("added", "removed", "replaced", "kept"):
        out[f"cells_{change}"] = sum(c["change"] == change for c in cells)
    out |= {"episodes_added": added, "episodes_removed": removed, "episodes_kept": kept,
            "f_shared_before": _mean([c["f_a"] for c in shared]),
            "f_shared_after": _mean([c["f_b"] for c in shared])}
    for side in ("a", "b"):
        out[f"f_mean_{side}"], out[f"episodes_{side}"] = means[side]
    return out


def _figures(con: duckdb.DuckDBPyConnection, f: str):
    """What :func:`diff` counts, from one connection holding both episodes tables."""
    cells = _cells(con, f).to_pylist()
    episodes = con.execute(DIFF_EPISODES_SQL).fetchone()
    f_sql = indicator_sql(f)
    means = {side: con.execute(f"SELECT avg({f_sql}), count(*) FROM "
                               f"{f_input(side + '_episodes')}").fetchone()
             for side in ("a", "b")}
    return cells, episodes, means, f


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _on_both(a: Version, b: Version, f: str | None, work):
    """``work(con, f)`` on a locked-down connection with both episodes tables, in a process of
    its own within the query limits (:func:`~irpo_data.base.sandbox.run_apart`), with the f to
    compare (default: the task card's). Versions of other tasks or grids are refused, and an
    indicator that fails is one line naming it."""
    if a.task != b.task or a.manifest.get("grid") != b.manifest.get("grid"):
        raise SchemaMismatch(f"{a.label} is of task {a.task!r} and {b.label} of {b.task!r}: "
                             "their goal cells cannot be compared")
    card = b.card
    f = f or (card.default_f if card else "neg_length")
    if not f.startswith("sql:"):
        indicator_sql(f)  # an unknown f is refused before any work; an expression is parsed
        # with the work, within its time limit
    tables = (a.episodes().drop_columns(["final_obs"]), b.episodes().drop_columns(["final_obs"]))

    def job(_warn):
        con = duckdb.connect(":memory:")
        try:
            con.register("a_episodes", tables[0])
            con.register("b_episodes", tables[1])
            lock_down(con, readable=[])
            return work(con, f)
        except duckdb.Error as e:
            raise InvalidData(f"indicator {shown(f)} failed: {str(e).splitlines()[0]}") from None
        finally:
            con.close()

    return run_apart(job, what=f"indicator {shown(f)}")
