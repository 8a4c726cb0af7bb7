"""Records are parsed, not trusted: a damaged eval, run, manifest or policy card is named by
verify and left out of sql, runs, list and policies, and never raises a traceback there."""

from __future__ import annotations

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import irpo_data
from irpo_data.base import fsutil
from irpo_data.core.records import eval_problem, run_problem, runs
from tests.factories import reach_version

RUN = {"id": "run-1", "status": "finished", "config": {"task": "reach", "iterations": 1},
       "steps": [{"iteration": 0, "kind": "demos", "output": "x"}], "created": "today"}
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                max_size=3),
    max_leaves=6)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    store = irpo_data.init_store(tmp_path_factory.mktemp("records") / "store")
    reach_version(store, [(1, 5), (2, 6)], name="kept")
    damaged = reach_version(store, [(3, 7)], seed=9, name="target")
    record = store.record_eval(policy="p" * 64, task="reach", goals="grid", seed=3,
                               metrics={"success_rate": 0.5, "return_mean": -4.0})
    (store.root / "runs").mkdir(exist_ok=True)
    (store.root / "runs" / "run-1.json").write_text(json.dumps(RUN))
    staged = store.policies.staging()
    (staged / "weights.pt").write_bytes(b"tensors")
    policy = store.policies.commit(staged, {"algo": "bc", "task": "reach", "dataset": damaged.id},
                                   "pol")
    ckpt = store.root / "checkpoints" / "ppo-0123456789abcdef"
    ckpt.mkdir(parents=True)
    (ckpt / "tensors.pt").write_bytes(b"tensors")
    (ckpt / "state.json").write_text(json.dumps({
        "format": "irpo-ppo-checkpoint/1", "index": 1, "num_timesteps": 2048, "n_updates": 5,
        "episode_num": 3, "warmup_steps_done": 0, "kl_history": [],
        "tensors_sha256": fsutil.sha256_file(ckpt / "tensors.pt")}))
    files = {"eval": f"evals/{record['id']}.json", "run": "runs/run-1.json",
             "checkpoint": "checkpoints/ppo-0123456789abcdef/state.json",
             "manifest": f"versions/{damaged.id}/manifest.json",
             "card": f"policies/{policy.id}/card.json"}
    return store.root, files


def _damage(path, how, data):
    text = path.read_text()
    if how == "truncate":
        path.write_text(text[: data.draw(st.integers(1, len(text.rstrip()) - 1))])
    elif how == "nest":
        depth = data.draw(st.integers(70, 100_000))
        path.write_text("[" * depth + "]" * depth)
    elif how == "bytes":
        path.write_bytes(data.draw(st.binary(min_size=1, max_size=64)).replace(b"{", b"\xff"))
    else:  # a checked field replaced by a value of another type
        record = json.loads(text)
        key = data.draw(st.sampled_from(sorted(set(record) & {
            "id", "seed", "policy", "metrics", "goals", "status", "config", "steps",
            "parents", "op", "task", "segments", "files", "algo", "dataset", "format",
            "num_timesteps", "index", "tensors_sha256"})))
        value = data.draw(JSON_VALUES.filter(lambda v: type(v) is not type(record[key])))
        record[key] = value
        path.write_text(json.dumps(record))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(),
       kind=st.sampled_from(["eval", "run", "manifest", "card", "checkpoint"]),
       how=st.sampled_from(["truncate", "nest", "bytes", "retype"]))
def test_a_damaged_record_is_named_and_the_rest_still_answers(pristine, tmp_path_factory, data,
                                                              kind, how):
    root, files = pristine
    copy = tmp_path_factory.mktemp("damaged") / "store"
    shutil.copytree(root, copy)
    _damage(copy / files[kind], how, data)
    store = irpo_data.open_store(copy)
    report = store.verify()
    assert report.ok is False
    assert any(p.startswith(files[kind]) or files[kind].split("/")[1][:12] in p
               for p in report.problems), (kind, how, report.problems)
    heard: list[str] = []
    assert store.sql("SELECT count(*) AS n FROM kept.episodes", warn=heard.append
                     ).column("n").to_pylist() == [2]
    store.sql("SELECT * FROM evals, runs, versions, policies", warn=heard.append)
    assert [r["status"] for r in runs(store)] == ["damaged" if kind == "run" else "finished"]
    listed = {v.name for v in store.list_versions()}
    assert listed == ({"kept"} if kind == "manifest" else {"kept", "target"})
    assert len(store.evals()) == (0 if kind == "eval" else 1)
    assert len(store.policies.list(warn=heard.append)) == (0 if kind == "card" else 1)
    if kind in ("eval", "card"):
        assert any("damaged" in line and "left out" in line for line in heard), heard


def test_an_eval_record_is_checked_against_its_id():
    core = {"policy": "p", "task": "reach", "goals": "grid", "seed": 1,
            "metrics": {"success_rate": 1.0}, "run": None, "step": None}
    import hashlib

    eid = hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()
    good = {"id": eid, **core, "created": "now"}
    assert eval_problem(good, eid) is None
    assert eval_problem(good | {"seed": 2}, eid) == "its content does not hash to its id"
    assert "64-bit" in eval_problem(good | {"seed": 2**63}, eid)
    assert "64-bit" in eval_problem(good | {"seed": "abc"}, eid)


@pytest.mark.parametrize("value", ["abc", "0.5", True, [1], {"a": 1}])
def test_an_eval_record_with_a_metric_that_is_no_number_is_damaged(value):
    import hashlib

    core = {"policy": "p", "task": "reach", "goals": "grid", "seed": 1,
            "metrics": {"success_rate": value, "return_mean": -3.0}, "run": None, "step": None}
    eid = hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()
    assert eval_problem({"id": eid, **core, "created": "now"}, eid) == \
        "its metrics are not an object of numbers"


def test_a_run_step_with_a_metric_that_is_no_number_is_damaged():
    step = {"iteration": 1, "kind": "eval_bc", "output": None,
            "metrics": {"success_rate": 0.5, "policy": "p" * 64, "task": "reach"}}
    assert run_problem(RUN | {"steps": [step]}, "run-1") is None
    step["metrics"] = step["metrics"] | {"return_mean": "lots"}
    assert run_problem(RUN | {"steps": [step]}, "run-1") == \
        "a step's metrics are not an object of numbers"


@pytest.mark.parametrize("change, why", [
    ({"config": "x"}, "config is not an object"),
    ({"config": {"task": "reach", "iterations": "abc"}}, "iterations 'abc'"),
    ({"config": {"task": "reach", "iterations": -5}}, "iterations '-5'"),
    ({"steps": 5}, "steps are not a list"),
    ({"status": "weird"}, "status 'weird'"),
])
def test_a_run_record_of_the_wrong_shape_is_named(change, why):
    assert why in run_problem(RUN | change, "run-1")


def test_json_records_are_bounded_in_size_and_depth():
    with pytest.raises(ValueError, match="nested"):
        fsutil.parse_json("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="deeper than 64"):
        fsutil.parse_json("[" * 65 + "]" * 65)
    with pytest.raises(ValueError, match="more than"):
        fsutil.parse_json(b" " * 100, max_bytes=10)
    assert fsutil.parse_json('{"a": [1, {"b": 2}]}') == {"a": [1, {"b": 2}]}
