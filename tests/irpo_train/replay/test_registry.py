"""The operation registry: every registered op replays to the same id (the test is generated
from the registry, so an op added without a maker here, or without a working replay, fails it),
and each op's parameters read back exactly the record they came from."""

from __future__ import annotations

import pytest

import irpo_data
from irpo_train.replay.recorded import lineage
from irpo_train.replay.registry import OPS, op_of
from irpo_train.replay.reproduce import reproduce
from tests.factories import reach_version
from tests.irpo_train.loop.test_cycle import tiny


def _cycle(store, tmp_path):
    from irpo_train.loop.cycle import run_cycle

    run = run_cycle(store, tiny(iterations=1, select_every=256, select_goals="sample:4"))
    return run["id"]


def _import(store, tmp_path):
    source = reach_version(store, [(1, 5), (2, 9), (3, 4)], name="made")
    store.export_parquet(source, tmp_path / "exported")
    store.import_parquet(tmp_path / "exported", name="imported")
    return store.filter("imported", "length > 4", order_by="length DESC", name="long").id


def _play(store, tmp_path):
    pytest.importorskip("jsbsim")
    from irpo_train.rollouts.rollout import record_play

    flights, _ = record_play(store, "attitude", 1, 60.0, name="play")
    return store.relabel(flights, name="play_demos")[0].id


MAKERS = {"demos": _cycle, "bc": _cycle, "kl_ppo": _cycle, "rollout": _cycle, "boost": _cycle,
          "import": _import, "filter": _import, "play": _play, "relabel": _play}
"""For each op, what makes a node of it (and its lineage) in a store: the head to reproduce."""


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out: dict = {}

    def get(maker):
        if maker not in out:
            folder = tmp_path_factory.mktemp(maker.__name__.strip("_"))
            store = irpo_data.init_store(folder / "store")
            out[maker] = (store, maker(store, folder))
        return out[maker]
    return get


@pytest.fixture(scope="module")
def replayed(made):
    """Each maker's head reproduced once (the ops of one maker share it)."""
    out: dict = {}

    def get(maker):
        if maker not in out:
            store, head = made(maker)
            out[maker] = reproduce(store, head)
        return out[maker]
    return get


@pytest.mark.parametrize("op", sorted(OPS))
def test_every_registered_op_replays_to_the_same_id(op, replayed):
    assert op in MAKERS, f"op {op!r} is registered but no test makes a node of it"
    result = replayed(MAKERS[op])
    ours = [n for n in result.nodes if n.op == op]
    assert ours, f"the maker of {op!r} made no node of it"
    assert [(n.label, n.status, n.field) for n in result.nodes if n.status != "same"] == []


@pytest.mark.parametrize("maker", sorted(set(MAKERS.values()), key=lambda m: m.__name__))
def test_each_op_s_parameters_are_exactly_its_record(maker, made):
    store, head = made(maker)
    heads = [head] if not head.startswith("run-") else \
        [s["output"] for s in store.run(head)["steps"] if s.get("output")]
    for rec in lineage(store, heads):
        op = op_of(rec)
        recorded = rec.params if rec.kind == "version" else rec.record
        assert op.params(rec).record() == recorded, rec.op
        assert len(op.inputs(rec)) >= op.needs(rec)


def test_log_s_summary_comes_from_the_op_s_entry():
    from irpo_train.replay.registry import summary

    assert summary("boost", {"f": "neg_length", "key": "goal", "added": 2, "base": "x"}) == \
        "f=neg_length key=goal added=2"
    assert summary("filter", {"where": "true", "kept": 3}) == "kept=3"
    assert summary("no-such-op", {"f": 1}) == ""
    assert summary("missing", {"problem": "gone"}) == "problem=gone"
