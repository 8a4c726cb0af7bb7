"""A cycle's report: per iteration the paper's columns, as records and PNG plots.

Demonstrations (quantity, length mean ± std, smoothness, coverage of the grid) come from
:func:`irpo_data.ops.stats.stats` of the versions the run names; policy figures from its eval steps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from irpo_data.ops.stats import stats
from irpo_train.cycle import load_run


def report(store, run_id: str) -> list[dict[str, Any]]:
    """One record per iteration (0 = D_0) with at least ``iteration``, ``dataset``, ``demos``,
    ``demo_length_mean``, ``coverage``, ``bc_success``, ``ppo_success``, ``bc_return``,
    ``ppo_return``."""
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


def _record(store, k: int, dataset: str, eval_bc, eval_ppo) -> dict[str, Any]:
    s = stats(store.get(dataset))
    out = {"iteration": k, "dataset": dataset, "demos": s["episodes"],
           "demo_length_mean": s["length_mean"], "demo_length_std": s["length_std"],
           "smoothness_mean": s["smoothness_mean"], "smoothness_std": s["smoothness_std"],
           "goals_covered": s["goals_covered"], "coverage": s["coverage"],
           "difficulty_counts": (s.get("difficulty_histogram") or {}).get("counts")}
    for label, step in (("bc", eval_bc), ("ppo", eval_ppo)):
        m = (step or {}).get("metrics", {})
        out[f"{label}_success"] = m.get("success_rate")
        out[f"{label}_return"] = m.get("return_mean")
        out[f"{label}_length"] = m.get("length_mean")
    return out


def plot_report(store, run_id: str, records: list[dict[str, Any]], out: str | Path) -> list[Path]:
    """demos.png (length and coverage by iteration, paper Fig. 3), policies.png (success of
    π_k^0 and π_k*), lineage.png (the run's DAG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ks = [r["iteration"] for r in records]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.errorbar(ks, [r["demo_length_mean"] for r in records],
               yerr=[r["demo_length_std"] for r in records], marker="o", capsize=3)
    a.set(xlabel="iteration k", ylabel="demo length (mean ± std)", title="D_k length")
    b.plot(ks, [r["coverage"] or 0 for r in records], marker="o")
    b.set(xlabel="iteration k", ylabel="cells covered / grid", title="D_k coverage")
    paths = [_save(fig, out / "demos.png")]
    fig, ax = plt.subplots(figsize=(6, 4))
    pol = [r for r in records if r["iteration"] > 0]
    ax.plot([r["iteration"] for r in pol], [r["bc_success"] for r in pol], marker="o",
            label="π_k^0 (BC)")
    ax.plot([r["iteration"] for r in pol], [r["ppo_success"] for r in pol], marker="s",
            label="π_k* (KL-PPO)")
    ax.set(xlabel="iteration k", ylabel="success rate", ylim=(0, 1.05))
    ax.legend()
    paths.append(_save(fig, out / "policies.png"))
    paths.append(_lineage_plot(store, run_id, out / "lineage.png"))
    return paths


def _lineage_plot(store, run_id: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    run = load_run(store, run_id)
    nodes: dict[str, tuple[float, float, str]] = {}
    start = run["config"]["start"]
    if start:
        nodes[start] = (0, 0, store.names_of(start)[0] if store.names_of(start) else start[:8])
    column = {"demos": 0, "bc": 1, "ppo": 2, "rollout": 3, "boost": 4}
    edges = []
    for s in run["steps"]:
        if s["kind"] not in column or not s.get("output"):
            continue
        x = (s["iteration"] - (0 if s["kind"] == "demos" else 1)) * 5 + column[s["kind"]]
        y = -s["iteration"] if s["kind"] != "demos" else 0
        nodes.setdefault(s["output"], (x, y, s.get("name") or s["output"][:8]))
        for key in ("dataset", "init", "policy", "base", "new"):
            if s.get(key):
                edges.append((s[key], s["output"]))
    fig, ax = plt.subplots(figsize=(max(6, len(nodes) * 1.2), 3 + run["config"]["iterations"]))
    for src, dst in edges:
        if src in nodes and dst in nodes and src != dst:
            (x0, y0, _), (x1, y1, _) = nodes[src], nodes[dst]
            ax.annotate("", (x1, y1), (x0, y0), arrowprops={"arrowstyle": "->", "color": "gray"})
    for x, y, label in nodes.values():
        ax.text(x, y, label, ha="center", va="center", fontsize=8,
                bbox={"boxstyle": "round", "fc": "#dde8f5"})
    ax.set_xlim(-1, max(x for x, _, _ in nodes.values()) + 1)
    ax.set_ylim(min(y for _, y, _ in nodes.values()) - 1, 1)
    ax.axis("off")
    ax.set_title(f"lineage of {run_id}")
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
