"""A cycle's report: per iteration the paper's columns, as records, PNG plots and (in
:mod:`irpo_train.report.report_page`) an HTML page.

Demonstrations (quantity, length mean ± std, smoothness, coverage of the grid) come from
:func:`irpo_data.ops.stats.stats` of the versions the run names; policy figures from its eval steps.
A version or a policy is reported as the versions of its lineage, oldest first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irpo_data.base.outputs import OutputFolder
from irpo_data.ops.lineage import log
from irpo_data.ops.stats import stats
from irpo_data.task.rules import measured_by_return
from irpo_data.views.lineage_graph import plot_lineage
from irpo_data.views.report_figures import by_return, plot_demos, plot_policies
from irpo_train.loop.cycle import load_run


def report(store, ref: str) -> list[dict[str, Any]]:
    """For a run, one record per iteration (0 = D_0) with at least ``iteration``, ``dataset``,
    ``demos``, ``demo_length_mean``, ``coverage``, ``goals_succeeded``, ``bc_success``,
    ``ppo_success``, ``bc_return``, ``ppo_return`` and ``ppo_below_bc``; for a version or a
    policy, one record per version of its lineage (``iteration`` None). ``measure`` says what
    the task is measured by: ``success`` (goal cells or a success rule) or ``return`` (one cell,
    no success rule: the coverage and success fields are None)."""
    kind, target = store.find(ref)
    if kind != "run":
        return lineage_records(store, target)
    return run_records(store, target)


def run_records(store, run_id: str) -> list[dict[str, Any]]:
    """The per-iteration records of a run (:func:`report`)."""
    run = load_run(store, run_id)
    steps = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    start = run["config"]["start"] or steps.get((0, "demos"), {}).get("output")
    records = []
    if start:
        records.append(_record(store, 0, start, None, None))
    for k in range(1, run["config"]["iterations"] + 1):
        boost = steps.get((k, "boost"))
        if boost is None:
            break
        record = _record(store, k, boost["output"], steps.get((k, "eval_bc")),
                         steps.get((k, "eval_ppo")))
        record["bc_policy"] = (steps.get((k, "bc")) or {}).get("output")
        record["ppo_policy"] = (steps.get((k, "ppo")) or {}).get("output")
        records.append(record)
    return records


def lineage_records(store, node_id: str) -> list[dict[str, Any]]:
    """One record per version in the lineage of ``node_id`` (a version or a policy), oldest
    first."""
    entries = sorted(store.log_of(node_id), key=lambda e: -e["depth"])
    return [_record(store, None, e["id"], None, None) for e in entries if e["kind"] == "version"]


def _record(store, k: int, dataset: str, eval_bc, eval_ppo) -> dict[str, Any]:
    version = store.get(dataset)
    s = stats(version)
    out = {"iteration": k, "dataset": dataset, "dataset_name": version.name,
           "demos": s["episodes"],
           "demo_length_mean": s["length_mean"], "demo_length_std": s["length_std"],
           "demo_return_mean": s["return_mean"], "demo_return_std": s["return_std"],
           "smoothness_mean": s["smoothness_mean"], "smoothness_std": s["smoothness_std"],
           "measure": "return" if measured_by_return(version.card) else "success",
           "goals_covered": s.get("goals_covered"), "coverage": s.get("coverage"),
           "goals_succeeded": s.get("goals_succeeded"), "goal_cells": s.get("goal_cells"),
           "coverage_successful": s.get("coverage_successful"),
           "difficulty_counts": (s.get("difficulty_histogram") or {}).get("counts")}
    for label, step in (("bc", eval_bc), ("ppo", eval_ppo)):
        m = (step or {}).get("metrics", {})
        out[f"{label}_success"] = m.get("success_rate")
        out[f"{label}_return"] = m.get("return_mean")
        out[f"{label}_length"] = m.get("length_mean")
    out["ppo_below_bc"] = ppo_below_bc(out)
    return out


def ppo_below_bc(record: dict[str, Any]) -> bool | None:
    """The cycle's verdict on iteration k: whether π_k* is below its π_k^0 on the cycle's
    goals, a lower success rate, or the same one and a lower mean return; on a task without
    success (neither has a rate), a lower mean return. None where either was not evaluated.
    The report's table and figures show it from the record (``ppo_below_bc``)."""
    bc = (record.get("bc_success"), record.get("bc_return"))
    ppo = (record.get("ppo_success"), record.get("ppo_return"))
    if bc[0] is None and ppo[0] is None and None not in (bc[1], ppo[1]):
        return ppo[1] < bc[1]
    if None in bc or None in ppo:
        return None
    return ppo[0] < bc[0] or (ppo[0] == bc[0] and ppo[1] < bc[1])


def plot_report(store, run_id: str, records: list[dict[str, Any]], out: str | Path,
                overwrite: bool = False) -> list[Path]:
    """demos.png (length and coverage by iteration, paper Fig. 3), policies.png (success, return
    and length of π_k^0 and π_k*), lineage.png (the run's DAG), in the folder ``out``: the
    tool's own (:class:`irpo_data.base.outputs.OutputFolder`; one of other files only with
    ``overwrite``)."""
    with OutputFolder(out, "report plots", overwrite=overwrite, store=store.root) as folder:
        plot_demos(records, folder.file("demos.png"))
        plot_policies(records, folder.file("policies.png"))
        nodes = run_nodes(store, load_run(store, run_id))
        plot_lineage(nodes, folder.file("lineage.png"), f"Lineage of {run_id}")
    return [folder.path / name for name in ("demos.png", "policies.png", "lineage.png")]


def run_nodes(store, run: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every version and policy a run wrote or started from, with their ancestors (id →
    :func:`irpo_data.ops.lineage.node`)."""
    index = store.name_index()
    nodes: dict[str, dict[str, Any]] = {}
    outputs = [run["config"].get("start")] + [s.get("output") for s in run["steps"]
                                              if s["kind"] in ("demos", "bc", "ppo", "rollout",
                                                               "boost")]
    for output in outputs:
        if output and output not in nodes:
            for entry in log(store, output, index):
                nodes.setdefault(entry["id"], entry)
    return nodes


@dataclass(frozen=True)
class ReportColumn:
    """A column of the iteration table, which the page (:mod:`irpo_train.report.report_page`)
    and the terminal (``irpo-data report``) both draw from :data:`ITERATION_COLUMNS`: the record's
    field, how the page heads and writes it, and how a terminal, which has less room, does."""

    field: str
    header: str | None
    """The page's header (None: the terminal's column only)."""
    short: str | None
    """The terminal's header (None: the page's column only)."""
    spec: str = ""
    """How a value is written (``format``'s spec); None is an empty cell."""
    short_spec: str | None = None
    """The terminal's spec, where it is not ``spec``."""
    kind: str = "number"
    """``number``, ``text`` (left-aligned) or ``verdict`` (yes, no or empty)."""
    group: str = ""
    """The page's header over it: ``demos``, ``bc`` or ``ppo``."""
    measure: str = ""
    """``success`` or ``return``: shown only for a task measured so ("" for either)."""
    run_only: bool = False
    """The page shows it only for a run (a terminal always has every column)."""
    std: str | None = None
    """The field of this mean's ± std, which a terminal writes in the same cell."""
    lineage_header: str | None = None
    """The page's header in the report of a version or a policy, where it is not ``header``."""


ITERATION_COLUMNS: tuple[ReportColumn, ...] = (
    ReportColumn("iteration", "iteration k", "k", run_only=True),
    ReportColumn("dataset_name", "dataset D_k", "D_k", kind="text", lineage_header="version"),
    ReportColumn("dataset", None, "id", ".8s"),
    ReportColumn("demos", "episodes", "demos", "d", group="demos"),
    ReportColumn("demo_return_mean", "mean return", "return", ".2f", ".1f", group="demos",
                 measure="return", std="demo_return_std"),
    ReportColumn("demo_return_std", "± std", None, ".2f", group="demos", measure="return"),
    ReportColumn("demo_length_mean", "mean length (steps)", "length", ".2f", group="demos",
                 std="demo_length_std"),
    ReportColumn("demo_length_std", "± std (steps)", None, ".2f", group="demos"),
    ReportColumn("goals_succeeded", "cells with a successful demo", "cells succeeded", "d",
                 group="demos", measure="success"),
    ReportColumn("goal_cells", "of the grid's cells", None, "d", group="demos",
                 measure="success"),
    ReportColumn("coverage_successful", "share of the grid", None, ".2%", group="demos",
                 measure="success"),
    *(column for key, label in (("bc", "BC"), ("ppo", "π*")) for column in (
        ReportColumn(f"{key}_success", "success rate", f"{label} success", ".3f", ".2f",
                     group=key, measure="success", run_only=True),
        ReportColumn(f"{key}_return", "mean return", f"{label} return", ".2f", ".1f",
                     group=key, run_only=True),
        ReportColumn(f"{key}_length", "mean episode length (steps)", None, ".2f", group=key,
                     run_only=True))),
    ReportColumn("ppo_below_bc", "π_k* below π_k^0", "π* below π^0", kind="verdict",
                 run_only=True),
)
"""The iteration table's columns, in order: the one definition of the page's and the
terminal's."""
STD_SPEC = ".1f"
"""How a terminal writes the ± std beside a mean."""


def iteration_columns(run: bool, returns: bool = False, terminal: bool = False
                      ) -> list[ReportColumn]:
    """The columns of a run's (``run``) or of a lineage's table, on the page or (``terminal``)
    in a terminal; ``returns``: a task measured by its return (one cell, no success rule),
    shown by the demos' and the policies' returns, without coverage or success."""
    skip = "success" if returns else "return"
    return [c for c in ITERATION_COLUMNS
            if c.measure != skip and (c.short if terminal else c.header) is not None
            and (terminal or run or not c.run_only)]


def terminal_rows(records: list[dict[str, Any]]) -> list[dict[str, str]]:
    """:func:`report`'s records as a terminal's table shows them: short headers, a mean and
    its ± std in one cell, numbers rounded to fit."""
    columns = iteration_columns(True, by_return(records), terminal=True)
    return [{c.short: _terminal_cell(c, r) for c in columns} for r in records]


def _terminal_cell(column: ReportColumn, record: dict[str, Any]) -> str:
    value = record.get(column.field)
    if value is None:
        return ""
    if column.kind == "verdict":
        return "yes" if value else "no"
    text = format(value, column.short_spec or column.spec)
    if column.std is not None and record.get(column.std) is not None:
        text += f"±{record[column.std]:{STD_SPEC}}"
    return text
