"""The lineage DAG as a picture: versions and policies as boxes, an arrow from each parent to
its child labelled with the child's operation, and where each box lies in the PNG (so a page can
link each one).

Layout: a node's row is its longest path from a root (parents above children); its column is
its role (datasets of record — imports, demos, boosts, filters — then BC policies, PPO policies,
rollouts), so a cycle reads D_{k-1} → π_k^0 → π_k* → D'_k → D_k down and across.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irpo_data.views.plots import _pyplot, _save

COLUMN = {"bc": 1, "kl_ppo": 2, "ppo": 2, "rollout": 3}
"""Column of a node by its op; every other op (imports, demos, boost, filter, relabel) is 0."""
FILL = {"version": "#dde8f5", "policy": "#fbe3cf"}
MAX_WIDTH = 10.8
"""Inches: 1188 px at 110 dpi, so the page shows the PNG at its own size and the links over
its boxes (an image map, in the PNG's pixels) land on them."""


@dataclass(frozen=True)
class Box:
    """A node's box in the PNG, in pixels from its top left corner."""

    id: str
    label: str
    left: int
    top: int
    right: int
    bottom: int


def layers(nodes: dict[str, dict[str, Any]]) -> dict[str, int]:
    """Each node's longest path from a root of ``nodes`` (parents outside it do not count)."""
    depth: dict[str, int] = {}

    def visit(nid: str, trail: frozenset[str]) -> int:
        if nid in depth:
            return depth[nid]
        parents = [p for p in nodes[nid]["parents"] if p in nodes and p not in trail]
        depth[nid] = 1 + max((visit(p, trail | {nid}) for p in parents), default=-1)
        return depth[nid]

    for nid in nodes:
        visit(nid, frozenset())
    return depth


def positions(nodes: dict[str, dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """(x, y) of each node: x its column (spread where a row holds several of one column), y
    minus its layer."""
    depth = layers(nodes)
    cells: dict[tuple[int, int], list[str]] = {}
    for nid in nodes:
        cells.setdefault((depth[nid], COLUMN.get(nodes[nid].get("op") or "", 0)), []).append(nid)
    out = {}
    for (row, column), ids in cells.items():
        for n, nid in enumerate(ids):
            out[nid] = (column + (n - (len(ids) - 1) / 2) * 0.9, -float(row))
    return out


def node_label(node: dict[str, Any]) -> str:
    """First name (else the short id), and what it is."""
    name = next((n for n in node.get("names") or [] if n), None) or node["id"][:12]
    if node["kind"] == "version":
        n = node.get("episodes", "?")
        return f"{name}\n{n} demo{'' if n == 1 else 's'}"
    if node["kind"] == "policy":
        return f"{name}\npolicy ({node.get('op')})"
    return f"{name}\n({node['kind']})"


def edge_label(child: dict[str, Any], parent: dict[str, Any]) -> str:
    """The child's op, with the parent's role where it has several (boost's base and new, a
    PPO policy's data and its start π_ref)."""
    op = child.get("op") or child["kind"]
    params = child.get("params") or {}
    if op == "boost":
        return "boost (base)" if params.get("base") == parent["id"] else "boost (new)"
    if child["kind"] == "policy" and len(child["parents"]) > 1:
        return f"{op} (data)" if parent["kind"] == "version" else f"{op} (init, π_ref)"
    return op


def plot_lineage(nodes: dict[str, dict[str, Any]], out: str | Path, title: str
                 ) -> tuple[Path, list[Box]]:
    """The DAG of ``nodes`` (id → :func:`irpo_data.ops.lineage.node`) as a PNG, and each
    node's box in it."""
    plt = _pyplot()
    pos = positions(nodes)
    xs = [x for x, _ in pos.values()]
    ys = [y for _, y in pos.values()]
    width = min(MAX_WIDTH, max(7.0, (max(xs) - min(xs) + 1.2) * 2.9))
    height = max(2.5, (max(ys) - min(ys) + 1) * 0.72 + 0.8)
    fig, ax = plt.subplots(figsize=(width, height))
    fig.set_dpi(110)
    ax.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.6)
    ax.axis("off")
    texts = {nid: ax.text(x, y, node_label(nodes[nid]), ha="center", va="center", fontsize=9,
                          zorder=3, bbox={"boxstyle": "round,pad=0.4",
                                          "fc": FILL.get(nodes[nid]["kind"], "#eeeeee"),
                                          "ec": "#555555"})
             for nid, (x, y) in pos.items()}
    ax.set_title(title)
    fig.tight_layout()  # before the arrows: their labels are placed in pixels
    for nid, node in nodes.items():
        for parent in node["parents"]:
            if parent in pos and parent != nid:
                others = [p for k, p in pos.items() if k not in (nid, parent)]
                bend = 0.2 if _passes_near(pos[parent], pos[nid], others) else 0.0
                _arrow(ax, (pos[parent], pos[nid]), (texts[parent], texts[nid]),
                       edge_label(node, nodes[parent]), bend)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = []
    for nid, text in texts.items():
        ext = text.get_bbox_patch().get_window_extent(renderer)
        h = fig.bbox.height
        boxes.append(Box(nid, node_label(nodes[nid]).replace("\n", ", "), int(ext.x0),
                         int(h - ext.y1), int(ext.x1 + 1), int(h - ext.y0 + 1)))
    return _save(fig, out, layout=False), boxes  # saved at 110 dpi, as drawn


def _passes_near(start, end, others, gap: float = 0.45) -> bool:
    """Whether the straight segment start → end passes within ``gap`` of another node."""
    (x0, y0), (x1, y1) = start, end
    length2 = (x1 - x0) ** 2 + (y1 - y0) ** 2 or 1.0
    for x, y in others:
        t = min(1.0, max(0.0, ((x - x0) * (x1 - x0) + (y - y0) * (y1 - y0)) / length2))
        if (x - x0 - t * (x1 - x0)) ** 2 + (y - y0 - t * (y1 - y0)) ** 2 < gap ** 2:
            return True
    return False


def _arrow(ax, ends, boxes, label: str, bend: float) -> None:
    """An arrow from box to box (bent by ``bend``, matplotlib's arc3 ``rad``), its label at
    the arc's midpoint."""
    from matplotlib.patches import FancyArrowPatch

    arrow = FancyArrowPatch(*ends, arrowstyle="-|>", mutation_scale=14, color="#666666",
                            connectionstyle=f"arc3,rad={bend}", patchA=boxes[0].get_bbox_patch(),
                            patchB=boxes[1].get_bbox_patch(), zorder=2, lw=1.1)
    ax.add_patch(arrow)
    (x0, y0), (x1, y1) = (ax.transData.transform(p) for p in ends)  # arc3 bends in pixels
    mx = (x0 + x1) / 2 + bend * (y1 - y0) / 2
    my = (y0 + y1) / 2 - bend * (x1 - x0) / 2
    ax.text(*ax.transData.inverted().transform((mx, my)), label, ha="center", va="center",
            fontsize=7.5, color="#333333", zorder=4,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85})
