"""``report REF --html DIR``: one page of a run (or of a version or a policy and its lineage),
``DIR/index.html`` with its PNGs beside it, nothing fetched from anywhere else.

Sections: the iteration table (the records of :func:`irpo_train.report.report.report`, each cell
holding its exact value), demos and policies by iteration, the lineage graph (each box links to
its node's details, as ``show`` gives them), coverage of the goal grid per iteration (cells new
in D_k in another colour), goal difficulty (paper Fig. 3), demo length per cell across each
boost, the PPO learning curves of every π_k* with the checkpoint selection kept, the stored
evaluations, and the commands that make it again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from irpo_data.base.errors import InvalidData
from irpo_data.base.outputs import OutputFolder
from irpo_data.ops.lineage import log
from irpo_data.task.rules import measured_by_return
from irpo_data.views import page
from irpo_data.views.lineage_graph import plot_lineage
from irpo_data.views.page import Column, Section, number
from irpo_data.views.plots import REPORT_CURVE_PANELS, difficulty_chart, plot_curves
from irpo_data.views.report_figures import (
    cell_lengths,
    plot_boost_lengths,
    plot_boost_returns,
    plot_coverage_by_iteration,
)
from irpo_train.replay.commands import lineage_commands, run_commands
from irpo_train.report.report import iteration_columns as report_columns
from irpo_train.report.report import report, run_nodes

FIGURES = ("demos.png", "policies.png", "lineage.png", "coverage.png", "difficulty.png",
           "boosts.png", "curves.png")
"""The PNGs a page may have beside it."""
PAGE = "index.html"


def iteration_columns(run: bool, by_return: bool = False) -> list[Column]:
    """The iteration table's columns on the page
    (:data:`irpo_train.report.report.ITERATION_COLUMNS`, which the terminal's table shows too):
    field, header, how it reads. ``by_return``: a task measured by its return (one cell, no
    success rule), shown by the demos' and the policies' returns, without coverage or success."""
    groups = {"demos": "demos of D_k" if run else "demos", "bc": "π_k^0 (BC)",
              "ppo": "π_k* (KL-PPO)"}
    cells = {"text": _text, "verdict": _below}
    return [Column(c.field, c.header if run else c.lineage_header or c.header,
                   cells.get(c.kind) or number(c.spec), align_left=c.kind != "number",
                   group=groups.get(c.group, ""))
            for c in report_columns(run, by_return)]


def _text(value: Any) -> str:
    return "" if value is None else page.esc(value)


def _below(value: Any) -> str:
    return {True: "<strong>yes: below its start</strong>", False: "no", None: ""}[value]


def html_report(store, ref: str, out: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the page of ``ref`` (a run, a version or a policy) into the folder ``out``;
    returns the page's path. The folder is the tool's own (:func:`page_folder`): a page drawn
    again replaces the files of the last one and removes the figures it no longer has."""
    kind, target = store.find(ref)
    with page_folder(store, out, overwrite) as folder:
        records = report(store, target)
        if kind == "run":
            parts = _run_parts(store, store.run(target), records, folder)
            title = f"IRPO run {target}: {store.run(target)['config']['task']}"
        else:
            parts = _node_parts(store, target, records, folder)
            title = f"{kind} {_label(store, target)}"
        sections = [s for s in parts if s is not None]
        intro = (f'<p class="note">Store <code>{page.esc(store.location)}</code>. Every figure '
                 "below is a PNG in this folder; the page fetches nothing else.</p>")
        text = page.render(title, sections, intro)
        folder.write(PAGE, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return folder.path / PAGE


def page_folder(store, out: str | os.PathLike, overwrite: bool = False) -> OutputFolder:
    """The page's folder (:class:`irpo_data.base.outputs.OutputFolder`), refused in one line
    when it lies inside a store (but for the store's own ``reports/``, which holds no data and
    is made here on first use; ``quickstart`` writes there), is a link or a file, has no parent
    folder, or holds files irpo-data did not write (unless ``overwrite``)."""
    reports = Path(os.path.abspath(store.root)) / "reports"
    if reports in Path(os.path.abspath(out)).parents:
        if os.path.islink(reports) or (os.path.lexists(reports) and not reports.is_dir()):
            raise InvalidData(f"refusing to write the report {out}: the store's {reports} is "
                              "not a folder of its own (a link or a file)")
        reports.mkdir(exist_ok=True)
    folder = OutputFolder(out, "report page", overwrite=overwrite, store=store.root)
    folder.check((*FIGURES, PAGE))  # a link at any of its names: refused before the work
    return folder


def check_folder(store, out: str | os.PathLike, overwrite: bool = False) -> Path:
    """:func:`page_folder`'s checks, before any work (the folder is not made)."""
    return page_folder(store, out, overwrite).path


def _label(store, node_id: str) -> str:
    names = store.name_index().get(node_id)
    return names[0] if names else node_id[:12]


# -- a run --------------------------------------------------------------------------------


def _run_parts(store, run: dict[str, Any], records: list[dict[str, Any]], folder: OutputFolder
               ) -> list[Section | None]:
    from irpo_data.views.report_figures import by_return, plot_demos, plot_policies

    versions = [(f"D_{r['iteration']} ({r['dataset_name'] or r['dataset'][:8]})",
                 store.get(r["dataset"])) for r in records]
    returns = by_return(records)
    table = page.table(iteration_columns(True, returns), records,
                       row_class=lambda r: "below" if r.get("ppo_below_bc") else "",
                       table_id="iterations")
    below = [r["iteration"] for r in records if r.get("ppo_below_bc")]
    lower = ("a lower mean return" if returns else
             "a lower success rate, or the same and a lower mean return")
    note = (f'<p class="note">Rows in red: π_k* below π_k^0 ({lower}) in '
            f"iteration{'s' * (len(below) > 1)} {', '.join(map(str, below))}.</p>" if below else
            '<p class="note">No iteration has π_k* below its π_k^0.</p>')
    if returns:
        note += ('<p class="note">The task has one cell and no success rule: it is measured by '
                 "its return (f), so no coverage or success rate is shown.</p>")
    note += _ppo_start_note(run["config"])
    config = page.pre(json.dumps(run["config"], indent=2))
    figures = ""
    if records:
        figures = (page.image(plot_demos(records, folder.file("demos.png")),
                              "demo length and coverage by iteration")
                   + page.image(plot_policies(records, folder.file("policies.png")),
                                ("return and length" if returns else
                                 "success, return and length") + " of the policies by iteration"))
    nodes = run_nodes(store, run)
    policies = [r["ppo_policy"] for r in records if r.get("ppo_policy")]
    return [
        Section("iterations", "Iterations", table + note
                + f"<details><summary>the run's config</summary>{config}</details>"),
        Section("by-iteration", "Demos and policies by iteration", figures) if figures else None,
        _lineage_section(store, nodes, folder, f"Lineage of {run['id']}"),
        _coverage_section(store, versions, folder),
        _difficulty_section(versions, folder),
        _boost_section(store, [(r["iteration"], records[n]["dataset"], r["dataset"])
                               for n, r in enumerate(records[1:])], folder),
        _curves_section(store, policies, folder),
        _evals_section(store, lambda e: e.get("run") == run["id"], returns),
        _commands_section(store, run=run),
        _nodes_section(store, nodes),
    ]


# -- a version or a policy ------------------------------------------------------------------


def _node_parts(store, target: str, records: list[dict[str, Any]], folder: OutputFolder
                ) -> list[Section | None]:
    entries = {e["id"]: e for e in log(store, target)}
    versions = [(_label(store, vid), store.get(vid)) for vid in _chain(entries, target)]
    boosts = [(n + 1, e["params"].get("base"), e["id"]) for n, e in enumerate(
        sorted((e for e in entries.values() if e["op"] == "boost"), key=lambda e: -e["depth"]))
        if e["params"].get("base") in entries]
    ppo = [e["id"] for e in sorted(entries.values(), key=lambda e: -e["depth"])
           if e["kind"] == "policy" and e["op"] == "kl_ppo"]
    policies = {e["id"] for e in entries.values() if e["kind"] == "policy"}
    from irpo_data.views.report_figures import by_return

    returns = by_return(records)
    table = page.table(iteration_columns(False, returns), records, table_id="iterations")
    return [
        Section("iterations", "Versions of its lineage", table),
        _lineage_section(store, entries, folder, f"Lineage of {_label(store, target)}"),
        _coverage_section(store, versions[-4:], folder),
        _difficulty_section(versions[-6:], folder),
        _boost_section(store, boosts, folder),
        _curves_section(store, ppo, folder),
        _evals_section(store, lambda e: e.get("policy") in policies, returns),
        _commands_section(store, node=target),
        _nodes_section(store, entries),
    ]


def _chain(entries: dict[str, dict[str, Any]], target: str) -> list[str]:
    """The versions a version grew from, oldest first: it, its first parent (a boost's base,
    a filter's source), that one's, …; for a policy, from the version it was trained on."""
    node = entries[target]
    if node["kind"] == "policy":
        data = [p for p in node["parents"] if entries.get(p, {}).get("kind") == "version"]
        node = entries[data[0]] if data else None
    chain: list[str] = []
    while node is not None and node["kind"] == "version" and node["id"] not in chain:
        chain.append(node["id"])
        first = next((p for p in node["parents"] if entries.get(p, {}).get("kind") == "version"),
                     None)
        node = entries.get(first) if first else None
    return chain[::-1]


# -- the sections ----------------------------------------------------------------------------


def anchor(node_id: str) -> str:
    return f"node-{node_id[:16]}"


def _ppo_start_note(config: dict[str, Any]) -> str:
    """Which start each iteration's PPO took: the paper's restart, or V(s) carried on."""
    if config.get("ppo_start", "restart") == "continue":
        return ('<p class="note">PPO start: <b>continue</b>: from iteration 2 on, V(s) started '
                "from π_{k-1}*'s (the actor and π_ref from π_k^0).</p>")
    return ('<p class="note">PPO start: <b>restart</b> (the paper): each iteration\'s PPO '
            "started V(s) afresh.</p>")


def _lineage_section(store, nodes: dict[str, dict[str, Any]], folder: OutputFolder, title: str
                     ) -> Section | None:
    if not nodes:
        return None
    path, boxes = plot_lineage(nodes, folder.file("lineage.png"), title)
    areas = [(anchor(b.id), b.label, (b.left, b.top, b.right, b.bottom)) for b in boxes]
    body = ('<div class="wide">'
            + page.image(path, "the lineage graph of the versions and policies", "lineage")
            + page.image_map("lineage", areas) + "</div>"
            + '<p class="note">Arrows run from parent to child, labelled with the operation '
              "that made the child. Click a box for its details (as <code>irpo-data show</code>"
              " gives them).</p>")
    return Section("lineage", "Lineage", body)


def _coverage_section(store, versions, folder: OutputFolder) -> Section | None:
    grid = versions[0][1].card.grid if versions and versions[0][1].card else None
    if grid is None:  # one cell: nothing to cover
        return None
    cells = [(label, v.episodes().column("goal_key").drop_null().to_numpy())
             for label, v in versions]
    path = plot_coverage_by_iteration(grid, cells, folder.file("coverage.png"))
    return Section("coverage", "Coverage of the goal grid", page.image(
        path, "goal cells with a demo per iteration, new cells in orange"))


def _difficulty_section(versions, folder: OutputFolder) -> Section | None:
    if not versions or versions[0][1].card is None or versions[0][1].card.grid is None:
        return None  # one cell: no goals to rank by difficulty
    path = difficulty_chart(versions, folder.file("difficulty.png"), size=(11, 4.5),
                            title="Goal difficulty of the demos in D_k (paper Fig. 3)")
    body = (page.image(path, "histogram of goal difficulty per iteration") if path else
            '<p class="note">The task defines no goal difficulty.</p>')
    return Section("difficulty", "Goal difficulty", body)


def _boost_section(store, boosts: list[tuple[int, str, str]], folder: OutputFolder
                   ) -> Section | None:
    """Demo length per cell across each boost; on a task measured by its return (one cell), the
    episodes' returns before and after each boost."""
    if not boosts:
        return None
    if measured_by_return(store.get(boosts[0][2]).card):
        pairs = [(k, _returns(store.get(a)), _returns(store.get(b))) for k, a, b in boosts]
        path = plot_boost_returns(pairs, folder.file("boosts.png"))
        return Section("boosts", "Episode returns across each boost",
                       page.image(path, "episode returns before and after each boost"))
    pairs = [(k, cell_lengths(store.get(a)), cell_lengths(store.get(b))) for k, a, b in boosts]
    path = plot_boost_lengths(pairs, folder.file("boosts.png"))
    return Section("boosts", "Demo length per cell across each boost",
                   page.image(path, "demo length per cell before and after each boost"))


def _returns(version):
    return version.episodes().column("return").to_numpy()


def _curves_section(store, policies: list[str], folder: OutputFolder) -> Section | None:
    curves = {}
    without = []
    for pid in policies:
        rec = store.policies.get(pid)
        label = rec.name or pid[:12]
        selection = rec.card.get("selection") or {}
        points = selection.get("curve") if isinstance(selection, dict) else None
        if points:
            curves[label] = (points, selection.get("chosen_timesteps"))
        else:
            without.append(label)
    if not curves and not without:
        return None
    body = ""
    if curves:
        path = plot_curves(curves, folder.file("curves.png"), panels=REPORT_CURVE_PANELS,
                           columns=2)
        body += page.image(path, "PPO learning curves of every π_k*")
        rows = [{"policy": label, "chosen_timesteps": chosen, "checkpoints": len(points)}
                for label, (points, chosen) in curves.items()]
        body += page.table([Column("policy", "policy", _text, align_left=True),
                            Column("chosen_timesteps", "checkpoint kept (env steps)",
                                   number("d")),
                            Column("checkpoints", "checkpoints scored", number("d"))], rows)
    if without:
        body += (f'<p class="note">No learning curve (trained without checkpoint selection): '
                 f"{page.esc(', '.join(without))}.</p>")
    return Section("curves", "PPO learning curves", body)


def _evals_section(store, keep, by_return: bool = False) -> Section:
    index = store.name_index()
    rows = []
    for e in store.evals():
        if not keep(e):
            continue
        m = e.get("metrics") or {}
        rows.append({"step": e.get("step"), "policy": (index.get(e["policy"]) or
                                                       [e["policy"][:12]])[0],
                     "goals": e["goals"] if len(e["goals"]) <= 40 else e["goals"][:37] + "…",
                     "seed": e["seed"], "success_rate": m.get("success_rate"),
                     "return_mean": m.get("return_mean"), "length_mean": m.get("length_mean"),
                     "episodes": m.get("episodes"), "created": (e.get("created") or "")[:19]})
    cols = [Column("step", "step", _text, align_left=True),
            Column("policy", "policy", _text, align_left=True),
            Column("goals", "goals", _text, align_left=True), Column("seed", "seed", number("d"))]
    if not by_return:
        cols.append(Column("success_rate", "success rate", number(".3f")))
    cols += [Column("return_mean", "mean return", number(".2f")),
             Column("length_mean", "mean episode length (steps)", number(".2f")),
             Column("episodes", "episodes", number("d")),
             Column("created", "when (UTC)", _text, align_left=True)]
    body = (page.table(cols, rows, table_id="evals") if rows else
            '<p class="note">No evaluation is stored for it.</p>')
    return Section("evals", "Stored evaluations", body
                   + '<p class="note">All of them: <code>irpo-data sql "SELECT * FROM evals"'
                     "</code>.</p>")


def _commands_section(store, run: dict[str, Any] | None = None, node: str | None = None
                      ) -> Section:
    lines = ["irpo-data init --store fresh-store", "export IRPO_STORE=fresh-store"]
    lines += run_commands(store, run) if run is not None else lineage_commands(store, node)
    return Section("commands", "Commands that make it again", page.pre("\n".join(lines), "commands")
                   + '<p class="note">In a fresh store, from the recorded config and lineage; '
                     "references are full ids, which the same bytes give again.</p>")


def _nodes_section(store, nodes: dict[str, dict[str, Any]]) -> Section:
    parts = []
    for nid, node in nodes.items():
        names = ", ".join(n for n in node.get("names") or [] if n) or "(no name)"
        parents = " ".join(f'<a href="#{anchor(p)}">{page.esc(_label(store, p))}</a>'
                           if p in nodes else page.esc(p[:12]) for p in node["parents"])
        details = page.pre(json.dumps(_shown(store, node), indent=2, default=str))
        parts.append(
            f'<section class="node" id="{anchor(nid)}"><h3>{page.esc(names)} '
            f"<small>({page.esc(node['kind'])}, {page.esc(node.get('op'))})</small></h3>"
            f"<p><code>{page.esc(nid)}</code>; parents: {parents or 'none'}</p>"
            f"<details><summary><code>irpo-data show {page.esc(nid[:12])}</code></summary>"
            f"{details}</details></section>")
    return Section("nodes", "Versions and policies", "".join(parts))


def _shown(store, node: dict[str, Any]) -> dict[str, Any]:
    """What ``show --format json`` prints of a node."""
    if node["kind"] == "version":
        v = store.get(node["id"])
        return {"kind": "version", "names": v.names, "manifest": v.manifest,
                "stats": store.stats(v)}
    if node["kind"] == "policy":
        rec = store.policies.get(node["id"])
        return {"kind": "policy", "names": list(rec.names), "card": rec.card}
    return node
