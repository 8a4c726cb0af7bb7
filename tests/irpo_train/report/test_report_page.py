"""The HTML page of a version made by data ops alone (no training): its lineage drawn with a
link per node, its coverage and boost figures, the command of each op, and nothing half
written when the page cannot be."""

from __future__ import annotations

import re

import pytest

from irpo_data.base.errors import InvalidData
from irpo_train.replay.commands import lineage_commands
from irpo_train.report.report import report
from irpo_train.report.report_page import html_report
from tests.factories import reach_version


@pytest.fixture
def filtered(store):
    base = reach_version(store, [(10, 40), (11, 30), (12, 20)], name="base")
    more = reach_version(store, [(11, 12), (13, 25)], seed=5, name="more")
    boosted = store.boost(base, more, f="neg_length", name="boosted")
    return store, store.filter(boosted, "length < 35", name="short"), (base, more, boosted)


def test_a_version_s_page_links_every_node_of_its_lineage(filtered, tmp_path):
    store, short, (base, more, boosted) = filtered
    page = html_report(store, "short", tmp_path / "page").read_text()
    areas = re.findall(r'<area shape="rect" coords="[\d,]+" href="#(node-[0-9a-f]+)"', page)
    ids = set(re.findall(r'<section class="node" id="(node-[0-9a-f]+)"', page))
    assert len(areas) == 4 and set(areas) == ids  # base, more, boosted, short
    for png in ("lineage.png", "coverage.png", "boosts.png"):
        assert f'src="{png}"' in page and (tmp_path / "page" / png).stat().st_size > 0
    assert "curves.png" not in page and "No evaluation is stored" in page
    rows = re.findall(r'<td class="text" data-key="dataset_name" data-value="&quot;(\w+)&quot;"',
                      page)
    assert rows == [r["dataset_name"] for r in report(store, "short")]
    assert set(rows) == {"base", "more", "boosted", "short"}


def test_the_commands_of_a_lineage_name_each_op_and_its_parameters(filtered):
    store, short, (base, more, boosted) = filtered
    lines = lineage_commands(store, short.id)
    assert f"irpo-data boost {base.id} {more.id} --f neg_length --key goal --name boosted" in lines
    assert f"irpo-data filter {boosted.id} --where 'length < 35' --name short" in lines
    assert sum(line.startswith("# no command makes this op (test)") for line in lines) == 2
    assert lines.index(next(x for x in lines if x.startswith("irpo-data boost"))) < lines.index(
        next(x for x in lines if x.startswith("irpo-data filter")))  # oldest first


def test_the_store_s_own_reports_folder_takes_a_page(filtered):
    """`quickstart` writes its page into the store's reports/, made on first use."""
    store, *_ = filtered
    page = html_report(store, "short", store.root / "reports" / "short")
    assert page == store.root / "reports" / "short" / "index.html" and page.is_file()
    assert store.verify().ok


def test_a_page_that_cannot_be_written_is_refused_whole(filtered, tmp_path):
    store, *_ = filtered
    (tmp_path / "file").write_text("x")
    with pytest.raises(InvalidData, match="is not a folder"):
        html_report(store, "short", tmp_path / "file")
    with pytest.raises(InvalidData, match="inside the store"):
        html_report(store, "short", store.root / "versions")
    assert (tmp_path / "file").read_text() == "x"


def _run_record(**fields):
    record = {"iteration": 1, "dataset": "ab" * 32, "dataset_name": "v3", "demos": 4,
              "demo_length_mean": 6.75, "demo_length_std": 2.2776, "demo_return_mean": -6.75,
              "demo_return_std": 2.2776, "goals_succeeded": 4, "goal_cells": 4096,
              "coverage_successful": 0.001, "bc_success": 0.5, "bc_return": -12.345,
              "bc_length": 17.25, "ppo_success": 0.25, "ppo_return": -10.0, "ppo_length": 20.5,
              "ppo_below_bc": True, "measure": "success"}
    return record | fields


@pytest.mark.parametrize("measure", ["success", "return"])
def test_the_terminal_and_the_page_draw_the_one_column_list(measure):
    from irpo_train.report.report import terminal_rows
    from irpo_train.report.report_page import iteration_columns

    returns = measure == "return"
    page = [c.key for c in iteration_columns(True, returns)]
    shown = terminal_rows([_run_record(measure=measure)])[0]
    fields = {"k": "iteration", "D_k": "dataset_name", "id": "dataset", "demos": "demos",
              "return": "demo_return_mean", "length": "demo_length_mean",
              "cells succeeded": "goals_succeeded", "BC success": "bc_success",
              "BC return": "bc_return", "π* success": "ppo_success",
              "π* return": "ppo_return", "π* below π^0": "ppo_below_bc"}
    on_page = [fields[h] for h in shown if h != "id"]
    assert on_page == [k for k in page if k in on_page]  # the page's order, fewer columns
    assert ("goals_succeeded" in page) is not returns and ("bc_success" in page) is not returns
    assert ("demo_return_mean" in page) is returns and ("return" in shown) is returns
    assert shown["id"] == "abababab" and shown["length"] == "6.75±2.3"
    assert shown["BC return"] == "-12.3" and shown["π* below π^0"] == "yes"
    if not returns:
        assert shown["BC success"] == "0.50" and shown["cells succeeded"] == "4"
    else:
        assert shown["return"] == "-6.8±2.3"


def test_a_lineage_s_page_has_no_policy_columns_and_its_terminal_rows_leave_them_empty():
    from irpo_train.report.report import terminal_rows
    from irpo_train.report.report_page import iteration_columns

    page = iteration_columns(False)
    assert [c.header for c in page[:2]] == ["version", "episodes"]
    assert not any(c.key.startswith(("bc_", "ppo_")) or c.key == "iteration" for c in page)
    lineage = {k: None for k in ("iteration", "bc_success", "bc_return", "ppo_success",
                                 "ppo_return", "ppo_below_bc")}
    row = terminal_rows([_run_record(**lineage)])[0]
    assert [row[h] for h in ("k", "BC success", "π* return", "π* below π^0")] == [""] * 4


@pytest.mark.parametrize("bc, ppo, below", [
    ((0.5, -10.0), (0.25, -5.0), True),    # a lower success rate, whatever the return
    ((0.5, -10.0), (0.75, -20.0), False),  # a higher one
    ((0.5, -10.0), (0.5, -12.0), True),    # the same rate and a lower mean return
    ((0.5, -10.0), (0.5, -10.0), False),   # the same on both: not below
    ((None, -10.0), (None, -12.0), True),  # a task without success: the return alone
    ((None, -10.0), (None, -8.0), False),
    ((0.5, -10.0), (None, None), None),    # π_k* not evaluated: no verdict
    ((None, None), (0.5, -1.0), None),
])
def test_the_verdict_ppo_below_bc(bc, ppo, below):
    from irpo_train.report.report import ppo_below_bc

    record = {"bc_success": bc[0], "bc_return": bc[1], "ppo_success": ppo[0],
              "ppo_return": ppo[1]}
    assert ppo_below_bc(record) is below
