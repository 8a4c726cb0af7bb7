"""`report RUN --html DIR` of a tiny cycle, opened in headless Chromium (Debian's chromium,
driven by Playwright): no console error, no request outside the page's folder, every image
drawn, and the iteration table's numbers those of `report --format json`."""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app

runner = CliRunner()
GOALS = "keys:1000,1300,1600,1900,2200,2500"
CYCLE = ("cycle", "--task", "reach", "--iterations", "1", "--goals", GOALS, "--ppo-steps", "512",
         "--value-warmup", "256", "--bc-epochs", "30", "--preset", "paper", "--select-every",
         "256")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def run(store, *args):
    return runner.invoke(app, [*args, "--store", str(store.root)])


@pytest.fixture(scope="module")
def cycled(tmp_path_factory):
    import irpo_data

    store = irpo_data.init_store(tmp_path_factory.mktemp("report") / "store")
    out = run(store, *CYCLE)
    assert out.exit_code == 0, out.output
    return store


def sync_playwright():
    try:
        from playwright.sync_api import sync_playwright as start
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install playwright==1.66.0; "
                    "it drives Debian's chromium, no browser download)")
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (apt-get install -y chromium)")
    return start()


def rendered(page_path: Path) -> dict:
    """What headless Chromium saw opening ``page_path``: console errors, requests (all and
    failed), images, the iteration table's cells, the lineage links and the page's ids."""
    seen: dict = {"errors": [], "requests": [], "failed": []}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda m: m.type == "error" and seen["errors"].append(m.text))
            page.on("pageerror", lambda e: seen["errors"].append(str(e)))
            page.on("request", lambda r: seen["requests"].append(r.url))
            page.on("requestfailed", lambda r: seen["failed"].append(r.url))
            page.goto(page_path.as_uri(), wait_until="load")
            seen["images"] = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.getAttribute('src'), e.complete, e.naturalWidth,"
                " e.naturalHeight, e.width])")
            seen["rows"] = page.eval_on_selector_all(
                "#iterations tbody tr", "rows => rows.map(r => [r.className, Array.from("
                "r.querySelectorAll('td')).map(td => [td.dataset.key, td.dataset.value, "
                "td.textContent])])")
            seen["links"] = page.eval_on_selector_all(
                "map[name=lineage] area", "as => as.map(a => [a.getAttribute('href'), "
                "a.coords])")
            seen["ids"] = page.eval_on_selector_all("[id]", "els => els.map(e => e.id)")
            seen["width"] = page.evaluate("document.documentElement.scrollWidth")
            seen["commands"] = page.inner_text("pre.commands")
        finally:
            browser.close()
    return seen


def shown_as(text: str, value) -> bool:
    """Whether a cell's text is ``value`` at the precision shown."""
    if value is None:
        return text == ""
    if isinstance(value, bool) or isinstance(value, str):
        return text != "" if isinstance(value, bool) else text == value
    if text.endswith("%"):
        decimals, number = len(text.split(".")[-1]) - 1, float(text[:-1]) / 100
        return abs(number - value) <= 0.5 * 10 ** -(decimals + 2) + 1e-12
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(float(text) - value) <= 0.5 * 10 ** -decimals + 1e-12


def test_the_page_renders_in_chromium_fetching_nothing_else(cycled, tmp_path):
    out = tmp_path / "report"
    made = run(cycled, "report", "run-1", "--html", str(out))
    assert made.exit_code == 0, made.output
    assert f"wrote {out / 'index.html'}" in made.output
    records = json.loads(run(cycled, "report", "run-1", "--format", "json").stdout)
    seen = rendered(out / "index.html")

    assert seen["errors"] == [] and seen["failed"] == []
    folder = out.as_uri() + "/"
    assert seen["requests"] and all(u.startswith(folder) for u in seen["requests"]), seen
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert sorted({src for src, *_ in seen["images"]}) == pngs
    assert {"demos.png", "policies.png", "lineage.png", "coverage.png", "boosts.png",
            "curves.png"} <= set(pngs)
    assert all(done and natural > 0 and h > 0 for _, done, natural, h, _ in seen["images"])
    assert seen["width"] <= 1280  # readable at 1280 px: nothing runs off to the side

    assert len(seen["rows"]) == len(records) == 2
    for (css, cells), record in zip(seen["rows"], records, strict=True):
        assert (css == "below") == bool(record["ppo_below_bc"])
        assert {"iteration", "demos", "demo_length_mean", "goals_succeeded", "bc_success",
                "bc_return", "bc_length", "ppo_success", "ppo_return", "ppo_length"} <= {
                    k for k, _, _ in cells}
        for key, value, text in cells:
            assert json.loads(value) == record[key], key
            assert shown_as(text.strip(), record[key]) or key == "ppo_below_bc", (key, text)

    lineage = next(img for img in seen["images"] if img[0] == "lineage.png")
    assert lineage[4] == lineage[2]  # shown at its own size, so the links sit on its boxes
    steps = json.loads(run(cycled, "show", "run-1", "--format", "json").stdout)["steps"]
    made = {s["output"] for s in steps if s["kind"] in ("demos", "bc", "ppo", "rollout",
                                                           "boost") and s["output"]}
    targets = [href for href, _ in seen["links"]]
    assert len(targets) == len(made) >= 3 and all(h[1:] in seen["ids"] for h in targets)
    for _, coords in seen["links"]:
        left, top, right, bottom = map(int, coords.split(","))
        assert 0 <= left < right <= lineage[2] and 0 <= top < bottom <= lineage[3]

    cycle = next(line for line in seen["commands"].splitlines()
                 if line.startswith("irpo-data cycle"))
    words = shlex.split(cycle)
    pairs = dict(zip(words[2::2], words[3::2], strict=False))
    given = dict(zip(CYCLE[1::2], CYCLE[2::2], strict=True))
    assert {k: pairs.get(k) for k in given} == given


def test_a_version_s_page_shows_its_lineage_and_the_commands_of_its_ops(cycled, tmp_path):
    out = tmp_path / "d1"
    made = run(cycled, "report", "run-1-D1", "--html", str(out))
    assert made.exit_code == 0, made.output
    page = (out / "index.html").read_text()
    assert "Versions of its lineage" in page and 'usemap="#lineage"' in page
    commands = re.search(r'<pre class="commands">(.*?)</pre>', page, re.S).group(1)
    assert "irpo-data demos --task reach --demonstrator pid --goals " + GOALS in commands
    boosted = json.loads(run(cycled, "show", "run-1-D1", "--format", "json").stdout)
    assert "irpo-data train bc --dataset" in commands
    assert ("irpo-data boost" in commands) == (boosted["manifest"]["op"]["kind"] == "boost")
    assert not re.search(r"""(src|href)=["'](https?:|//)""", page)


@pytest.mark.parametrize("args, message", [
    (("run-1", "--html", "{store}/inside"), "inside the store"),
    (("run-1-D1", "--plots", "{tmp}/plots"), "--plots draws a run's iterations"),
    (("run-1", "--html", "{tmp}/missing/deeper"), "does not exist"),
    (("nothing", "--html", "{tmp}/x"), "no version, policy or run 'nothing'"),
])
def test_bad_report_targets_are_one_line(cycled, tmp_path, args, message):
    args = [a.format(store=cycled.root, tmp=tmp_path) for a in args]
    out = run(cycled, "report", *args)
    assert out.exit_code != 0
    lines = [x for x in out.output.splitlines() if x.strip()]
    assert lines[-1].startswith("error: ") and message in lines[-1], lines
    assert "Traceback" not in out.output
    assert not (cycled.root / "inside").exists()


def test_quickstart_ends_with_the_path_of_its_page(tmp_path, monkeypatch):
    """The README's main job, at a tiny budget: its last line is the page it wrote."""
    from irpo_train.loop import cycle

    tiny = cycle.CycleConfig(task="reach", iterations=1, goals=GOALS, preset="paper",
                             total_timesteps=512, value_warmup_steps=256, bc_epochs=2,
                             select_every=256)
    monkeypatch.setattr(cycle, "quickstart_config", lambda: tiny)
    out = runner.invoke(app, ["quickstart", "--store", str(tmp_path / "store")])
    assert out.exit_code == 0, out.output
    page = tmp_path / "store" / "reports" / "run-1" / "index.html"
    assert out.stdout.strip().splitlines()[-1] == f"report: {page}"
    assert 'id="iterations"' in page.read_text() and (page.parent / "lineage.png").is_file()
