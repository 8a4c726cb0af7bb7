"""A tiny IRPO cycle end to end: lineage, resume after SIGKILL in each step kind, report."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import pytest

from irpo_data.base.errors import InvalidData, RunNotFound, SchemaMismatch
from irpo_data.ops.stats import stats
from irpo_train.base.progress import Reporter
from irpo_train.loop.cycle import load_run, new_run, resume, run_cycle
from irpo_train.report.report import plot_report, report
from irpo_train.task.cycle_config import CycleConfig

REPO = Path(__file__).resolve().parents[3]
GOALS = "keys:" + ",".join(str(k) for k in range(1000, 4096, 300))  # 11 goals


def tiny(**overrides) -> CycleConfig:
    values = dict(task="reach", iterations=2, goals=GOALS, total_timesteps=512,
                  value_warmup_steps=256, bc_epochs=30, kl_coef=[0.1], preset="paper")
    return CycleConfig(**(values | overrides))


RESOLVED: Counter = Counter()
"""What the finished cycle resolved in this process: card loads and goal specs, by name."""


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    import irpo_data
    import irpo_train.task.task as task_module

    load_task, choose_goals = task_module.load_task, task_module.choose_goals

    def counted_load(name, *args, **kwargs):
        RESOLVED[("card", name)] += 1
        return load_task(name, *args, **kwargs)

    def counted_choose(card, goals, seed=0, store=None):
        RESOLVED[("goals", goals, seed)] += 1
        return choose_goals(card, goals, seed, store)

    store = irpo_data.init_store(tmp_path_factory.mktemp("cycle") / "store")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(task_module, "load_task", counted_load)
        patch.setattr(task_module, "choose_goals", counted_choose)
        run = run_cycle(store, tiny())
    return store, run


def test_the_task_and_its_goals_are_resolved_once_for_the_whole_cycle(finished):
    """The cycle checks its config once and hands the task and the goal set to every step
    (the demos, both iterations' BC, PPO and its selection, the evaluations, the rollouts)."""
    store, run = finished
    assert len(run["steps"]) == 13  # demos, then six steps in each of two iterations
    assert RESOLVED == Counter({("card", "reach"): 1, ("goals", GOALS, 0): 1})


def test_the_cycle_leaves_linked_lineage(finished):
    store, run = finished
    steps = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    d0 = steps[(0, "demos")]["output"]
    pi1 = store.policies.get(steps[(1, "bc")]["output"])
    assert pi1.card["dataset"] == d0 and pi1.card["algo"] == "bc"
    star1 = store.policies.get(steps[(1, "ppo")]["output"])
    assert star1.card["init"] == pi1.id and star1.card["reference"] == pi1.id
    d1 = steps[(1, "boost")]["output"]
    if steps[(1, "rollout")]["output"] is not None:
        rolled = store.get(steps[(1, "rollout")]["output"])
        assert rolled.parents == [star1.id]
        assert store.get(d1).parents == [d0, rolled.id]
    pi2 = store.policies.get(steps[(2, "bc")]["output"])
    assert pi2.card["dataset"] == d1
    assert run["status"] == "finished"
    from irpo_data.ops.lineage import log

    ids = {e["id"] for e in log(store, steps[(2, "boost")]["output"])}
    assert {d0, d1} <= ids
    assert store.verify().ok


def test_pi0s_evaluation_is_its_first_checkpoint_score_and_equals_a_fresh_evaluation(finished):
    from irpo_train.loop.train import evaluate_policy

    store, run = finished
    steps = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    for k in (1, 2):
        step = steps[(k, "eval_bc")]
        assert step["episodes_of"] == "selection"
        again = evaluate_policy(store, steps[(k, "bc")]["output"], "reach", GOALS, seed=0)
        assert again.pop("goals") == GOALS  # the run's config names them
        assert step["metrics"] == again
        ppo = store.policies.get(steps[(k, "ppo")]["output"])
        first = ppo.card["selection"]["curve"][0]
        assert (first["return_mean"], first["success_rate"]) == (again["return_mean"],
                                                                 again["success_rate"])


def test_the_rollout_of_pi_star_is_its_kept_checkpoints_episodes_and_equals_a_fresh_one(
        finished, tmp_path):
    import irpo_data
    from irpo_train.rollouts.rollout import ActorSpec, record_evaluated

    store, run = finished
    steps = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    scratch = irpo_data.init_store(tmp_path / "scratch")
    for k in (1, 2):
        star = store.policies.get(steps[(k, "ppo")]["output"])
        fresh, stats, metrics = record_evaluated(
            scratch, "reach", ActorSpec("policy", str(star.folder), f"policy:{star.id}"), GOALS,
            parents=[star.id], like=store.get(steps[(k - 1, "boost" if k > 1 else "demos")]
                                              ["output"]).spec)
        rolled = steps[(k, "rollout")]
        assert rolled["episodes_of"] == "selection"  # not run again
        assert rolled["metrics"] == metrics | {"policy": star.id, "task": "reach"}
        assert (rolled["tried"], rolled["succeeded"], rolled["env_steps"]) == (
            stats.tried, stats.succeeded, stats.steps)
        if fresh is not None:
            assert rolled["output"] == fresh.id  # the same episodes, bit for bit
        else:
            assert rolled["output"] is None


def test_ppo_trains_on_the_cycles_own_sampled_cells(store):
    from irpo_train.loop.cycle import _Runner
    from irpo_train.task.task import Task

    config = tiny(goals="sample:7", seed=3)
    runner = _Runner(store, {"id": "run-9", "steps": []}, config.check(), lambda m: None,
                     Reporter())
    cells = Task.of("reach").goal_keys("sample:7", 3)
    assert runner.train_goals().spec == "keys:" + ",".join(str(int(k)) for k in cells)
    for k in (1, 2):  # PPO's seed is the cycle's + k: the same cells all the same
        seed = config.ppo_config(k, Task.of("reach")).seed
        assert list(Task.of("reach").goal_keys(runner.train_goals().spec, seed)) == list(cells)
    assert _Runner(store, {"id": "run-9", "steps": []}, tiny().check(), lambda m: None,
                   Reporter()).train_goals().spec == GOALS


def test_log_std_floor_reaches_each_ppo_and_is_recorded(finished):
    """Without a floor PPO starts from BC's σ (shift 0 on the card); with one above BC's σ the
    card records the floor and a positive shift, and π_ref is still the BC policy."""
    store, run = finished
    steps = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    plain = store.policies.get(steps[(1, "ppo")]["output"])
    assert plain.card["metrics"]["log_std_shift"] == 0.0
    assert plain.card["hyperparameters"]["log_std_floor"] is None
    floored = run_cycle(store, tiny(iterations=1, start=steps[(1, "boost")]["output"],
                                    log_std_floor=1.0, seed=7))
    ppo = store.policies.get(next(s["output"] for s in floored["steps"] if s["kind"] == "ppo"))
    bc = next(s["output"] for s in floored["steps"] if s["kind"] == "bc")
    assert ppo.card["hyperparameters"]["log_std_floor"] == 1.0
    assert ppo.card["metrics"]["log_std_shift"] > 0
    assert ppo.card["reference"] == bc


def test_report_numbers_equal_stats(finished, tmp_path):
    store, run = finished
    records = report(store, run["id"])
    assert [r["iteration"] for r in records] == [0, 1, 2]
    for r in records:
        s = stats(store.get(r["dataset"]))
        assert r["demos"] == s["episodes"]
        assert r["demo_length_mean"] == s["length_mean"]
        assert r["coverage"] == s["coverage"]
    assert records[1]["bc_success"] is not None and records[1]["ppo_return"] is not None
    paths = plot_report(store, run["id"], records, tmp_path)
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


def test_resume_of_a_finished_or_unknown_run(finished):
    store, run = finished
    with pytest.raises(InvalidData, match="is finished"):
        resume(store, run["id"])
    with pytest.raises(RunNotFound, match="no run 'run-99'"):
        resume(store, "run-99")
    with pytest.raises(RunNotFound, match="runs are named run-1"):
        resume(store, "../../outside")


def test_bad_configs(store):
    with pytest.raises(InvalidData, match="at least 1"):
        new_run(store, tiny(iterations=0))
    from tests.factories import flat_episode

    store.ingest([flat_episode(4)], task="halfcheetah", op="test")
    with pytest.raises(SchemaMismatch, match="of task 'halfcheetah'"):
        new_run(store, tiny(start="v1"))


KILLER = textwrap.dedent("""
    import os, signal, sys
    import irpo_data
    from irpo_data.core.policies import PolicyRegistry
    from irpo_data.store import Store
    from irpo_train.loop.cycle import resume

    store_root, run_id, target, when = sys.argv[1:5]

    def wrap(cls, method):
        real = getattr(cls, method)
        def patched(self, *args, **kwargs):
            name = kwargs.get("name") or (args[2] if len(args) > 2 else "")
            hit = str(name).endswith(target)
            if hit and when == "before":
                os.kill(os.getpid(), signal.SIGKILL)
            out = real(self, *args, **kwargs)
            if hit and when == "after":
                os.kill(os.getpid(), signal.SIGKILL)
            return out
        setattr(cls, method, patched)

    wrap(Store, "commit")
    wrap(PolicyRegistry, "commit")
    resume(irpo_data.open_store(store_root), run_id)
""")


SLOW = pytest.mark.slow  # the default suite kills the first import; -m slow all six steps


@pytest.mark.parametrize("target, when", [
    ("D0", "before"), pytest.param("pi1_0", "after", marks=SLOW),
    pytest.param("pi1_star", "before", marks=SLOW), pytest.param("R1", "after", marks=SLOW),
    pytest.param("D1", "before", marks=SLOW), pytest.param("D1", "after", marks=SLOW),
])
def test_resume_after_sigkill_in_each_step_kind(store, target, when):
    # PPO's learning rate is tiny, so pi1_star acts as pi1_0 and R1 is not empty.
    run_id = new_run(store, tiny(iterations=1, learning_rate=1e-12))
    proc = subprocess.run([sys.executable, "-c", KILLER, str(store.root), run_id, target, when],
                          cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert store.verify().ok
    run = resume(store, run_id)
    kinds = [(s["iteration"], s["kind"]) for s in run["steps"]]
    assert len(kinds) == len(set(kinds)) == 7  # demos + 6 steps, each once
    assert load_run(store, run_id)["status"] == "finished"
    names = [n for n in list(store.refs()) + list(store.policies.refs()) if n.startswith(run_id)]
    assert len(names) == len(set(names))
    assert not any(n.endswith("_2") for n in names)  # nothing was made twice
    store.gc()
    assert store.verify().ok and store.verify().leftovers == []


def test_config_errors_leave_no_run_file(store):
    for bad, message in ((tiny(goals="keys:a"), "keys:a"), (tiny(f="bogus"), "unknown indicator"),
                         (tiny(executor="spark"), "unknown executor"),
                         (tiny(task="halfcheetah", goals="sample:2"), "has no demonstrator")):
        with pytest.raises(InvalidData, match=message):
            new_run(store, bad)
    assert not list((store.root / "runs").glob("*.json"))


def test_a_single_goal_cycle_keeps_every_rollout_and_boosts_by_return(store):
    import numpy as np

    from irpo_data import Episode
    from irpo_train.tasks import make_env

    env = make_env("hopper")
    episodes = []
    for seed in range(3):  # a tiny D_E: random actions, as an imported file would give
        obs, _ = env.reset(seed=seed)
        rows, acts, rews, terms, truncs = [obs], [], [], [], []
        for _ in range(20):
            a = env.action_space.sample().astype(np.float32)
            obs, r, term, trunc, _ = env.step(a)
            rows.append(obs), acts.append(a), rews.append(r), terms.append(term)
            truncs.append(trunc or len(acts) == 20)
            if term:
                break
        episodes.append(Episode(np.array(rows, np.float32), np.array(acts), np.array(rews),
                                np.array(terms), np.array(truncs)))
    env.close()
    d0 = store.ingest(episodes, task="hopper", op="import")
    run = run_cycle(store, CycleConfig(task="hopper", iterations=1, start=d0.id,
                                       goals="sample:2", total_timesteps=512,
                                       value_warmup_steps=256, bc_epochs=2))
    steps = {s["kind"]: s for s in run["steps"]}
    assert steps["rollout"]["output"] is not None  # kept though Hopper reports no success
    d1 = store.get(steps["boost"]["output"])
    assert d1.manifest["op"]["params"]["key"] == "none" and len(d1) == len(d0)


class _StopAt(Reporter):
    """A cycle Reporter whose PPO callback is Ctrl-C at ``at`` env steps."""

    def __init__(self, at: int | None):
        self.at = at

    def ppo(self, label):
        from stable_baselines3.common.callbacks import BaseCallback

        at = self.at

        class Stop(BaseCallback):
            def _on_step(self) -> bool:
                if at is not None and self.num_timesteps >= at:
                    raise KeyboardInterrupt
                return True

        return Stop()


@pytest.mark.slow  # the CLI's Ctrl-C test resumes inside a PPO step in the default suite
def test_an_interrupted_ppo_step_resumes_from_its_checkpoint_and_ends_the_same(tmp_path):
    """Ctrl-C inside PPO, then --resume: the run continues from the PPO checkpoint (not from
    the start of the step) and commits the very policy an uninterrupted run commits."""
    import irpo_data

    config = dict(iterations=1, preset="authors", envs=2, env_processes=1, total_timesteps=2048,
                  value_warmup_steps=512, checkpoint_every=1024)
    whole_store = irpo_data.init_store(tmp_path / "whole")
    whole = run_cycle(whole_store, tiny(**config))
    cut_store = irpo_data.init_store(tmp_path / "cut")
    run_id = new_run(cut_store, tiny(**config))
    with pytest.raises(KeyboardInterrupt):
        resume(cut_store, run_id, progress=_StopAt(1800))
    heard: list[str] = []
    resumed = resume(cut_store, run_id, notify=heard.append, progress=_StopAt(None))
    assert any("resumed from the checkpoint at 1,024 env steps" in m for m in heard), heard

    def ppo(run):
        return next(s["output"] for s in run["steps"] if s["kind"] == "ppo")

    assert ppo(resumed) == ppo(whole)  # the policy id pins weights, curve and settings
    assert not any((cut_store.root / "runs" / f"{run_id}.ckpt").rglob("state.json"))


@pytest.mark.slow
def test_the_quickstart_shows_both_halves_working(tmp_path):
    """The README's main job: no iteration's π_k* is worse than its π_k^0 on the quickstart's
    goals (by more than 0.03 success), and the last iteration's better policy is clearly better
    than the first BC (+0.05 success)."""
    import irpo_data
    from irpo_train.loop.cycle import quickstart_config

    store = irpo_data.init_store(tmp_path / "store")
    run = run_cycle(store, quickstart_config())
    records = report(store, run["id"])[1:]
    for r in records:
        assert r["ppo_success"] >= r["bc_success"] - 0.03, records
    best_last = max(records[-1]["bc_success"], records[-1]["ppo_success"])
    assert best_last >= records[0]["bc_success"] + 0.05, records


def test_a_run_is_resumed_by_one_process_at_a_time(store):
    """Two resumes of one run would both redo its unfinished step: the second is refused."""
    from irpo_data.base import fsutil
    from irpo_data.base.errors import StoreLocked

    run_id = new_run(store, tiny(iterations=1))
    with fsutil.file_lock(store.root / "runs" / f"{run_id}.lock"):
        with pytest.raises(StoreLocked, match=f"run {run_id} is being run by another process"):
            resume(store, run_id)
    assert load_run(store, run_id)["steps"] == []  # nothing ran


def test_without_lambda_each_iteration_takes_its_presets():
    """No λ given: every PPO run takes its preset's λ (reach tuned 0.03, authors 0.1), as
    `train ppo` does; a λ given replaces it."""
    from irpo_train.task.task import Task

    task = Task.of("reach")
    for preset in ("tuned", "authors"):
        config = CycleConfig(task="reach", iterations=2, preset=preset)
        config.check()
        want = task.ppo_config(preset).kl_coef
        assert [config.ppo_config(k, task).kl_coef for k in (1, 2)] == [want, want]
    assert task.ppo_config("tuned").kl_coef != task.ppo_config("authors").kl_coef
    given = CycleConfig(task="reach", iterations=2, preset="tuned", kl_coef=[0.2, 0.5])
    assert [given.ppo_config(k, task).kl_coef for k in (1, 2)] == [0.2, 0.5]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.1])
def test_a_later_iterations_lambda_that_is_negative_or_not_finite_is_refused_before_any_work(bad):
    with pytest.raises(InvalidData, match="λ must be a finite number"):
        CycleConfig(task="reach", iterations=2, kl_coef=[0.1, bad]).check()


def test_a_run_file_with_the_old_names_still_resumes():
    config = CycleConfig.from_record({"task": "reach", "lambdas": [0.2], "ppo_steps": 1024,
                                      "value_warmup": 128, "ppo_lr": 3e-5})
    assert (config.kl_coef, config.total_timesteps, config.value_warmup_steps,
            config.learning_rate) == ([0.2], 1024, 128, 3e-5)


def test_a_cycle_aims_its_rollouts_at_the_worst_cells(store):
    run = run_cycle(store, tiny(iterations=1, rollout_goals="worst:2"))
    steps = {s["kind"]: s for s in run["steps"]}
    assert steps["eval_ppo"]["metrics"]["tried"] == 11  # evaluated apart, on the cycle's goals
    rolled = steps["rollout"]
    assert rolled["tried"] == 2  # the 2 covered cells of D_0 with the lowest f
    evals = store.sql("SELECT step, goals FROM evals ORDER BY step").to_pylist()
    assert {"step": "eval_ppo 1", "goals": GOALS} in evals


def test_bad_rollout_goals_are_refused(store):
    with pytest.raises(InvalidData, match="worst:N"):
        new_run(store, tiny(rollout_goals="worst:0"))


@pytest.mark.slow  # a minute: three attitude iterations (the play cycle below runs one in CI)
def test_a_tiny_attitude_cycle_runs_the_papers_lambda_schedule(store):
    pytest.importorskip("jsbsim")
    run = run_cycle(store, CycleConfig(task="attitude", iterations=3, kl_coef=[1e-3, 0.1, 0.1],
                                       goals="sample:4", total_timesteps=8192,
                                       value_warmup_steps=2048, bc_epochs=2))
    assert run["status"] == "finished"
    ppo = [s for s in run["steps"] if s["kind"] == "ppo"]
    assert [s["lambda"] for s in ppo] == [1e-3, 0.1, 0.1]
    by = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    d0 = by[(0, "demos")]["output"]
    pi1 = store.policies.get(by[(1, "bc")]["output"])
    assert pi1.card["dataset"] == d0 and pi1.task == "attitude"
    star = store.policies.get(by[(1, "ppo")]["output"])
    assert star.card["init"] == pi1.id and star.card["reference"] == pi1.id
    for k in (1, 2, 3):  # D_k is D_{k-1} boosted with D'_k, or D_{k-1} when D'_k is empty
        boost = by[(k, "boost")]
        assert boost["base"] == (d0 if k == 1 else by[(k - 1, "boost")]["output"])
        if boost["new"] is not None:
            assert store.get(boost["output"]).parents == [boost["base"], boost["new"]]


@pytest.mark.parametrize("rollout_goals",
                         ["uncovered:3", pytest.param("sample:3", marks=pytest.mark.slow)])
def test_a_cycle_rolls_out_on_a_goal_set_or_goals_of_its_own(store, rollout_goals):
    run = run_cycle(store, tiny(iterations=1, rollout_goals=rollout_goals))
    steps = {s["kind"]: s for s in run["steps"]}
    assert steps["rollout"]["tried"] == 3 and steps["eval_ppo"]["metrics"]["tried"] == 11


@pytest.mark.slow  # test_rollout.py checks the budget itself in the default suite
def test_a_cycle_spends_a_step_budget_on_each_rollout(store):
    run = run_cycle(store, tiny(iterations=1, rollout_goals="uncovered", rollout_steps=60))
    steps = {s["kind"]: s for s in run["steps"]}
    rolled = steps["rollout"]
    assert 1 <= rolled["tried"] <= 60  # a Reach episode is 1..50 steps
    assert steps["eval_ppo"]["metrics"]["tried"] == 11  # evaluated apart, on the cycle's goals
    if rolled["output"]:
        params = store.get(rolled["output"]).manifest["op"]["params"]
        assert params["max_steps"] == 60 and params["env_steps"] >= 60
    with pytest.raises(InvalidData, match="--rollout-steps"):
        new_run(store, tiny(rollout_steps=0))


def test_a_tiny_attitude_cycle_from_relabelled_play(store):
    """Table 4's loop: play -> relabel -> D_0 of the cycle; lineage runs back to the play."""
    pytest.importorskip("jsbsim")
    from irpo_train.rollouts.rollout import record_play

    flights, _ = record_play(store, "attitude", 1, 60.0, name="play")
    demos, _ = store.relabel(flights, name="play_demos")
    run = run_cycle(store, CycleConfig(task="attitude", iterations=1, start="play_demos",
                                       kl_coef=[1e-3], goals="sample:4", total_timesteps=8192,
                                       value_warmup_steps=2048, bc_epochs=2))
    by = {(s["iteration"], s["kind"]): s for s in run["steps"]}
    assert (0, "demos") not in by
    pi1 = store.policies.get(by[(1, "bc")]["output"])
    assert pi1.card["dataset"] == demos.id and demos.parents == [flights.id]
    assert by[(1, "boost")]["base"] == demos.id


def test_a_cycle_counts_its_ppo_in_the_env_steps_its_progress_shows():
    """The quickstart's header says what PPO's bar counts to: a separate warm-up comes on top
    of the PPO steps (65,536 + 8,192), one inside the budget does not."""
    from irpo_train.loop.cycle import quickstart_config
    from irpo_train.task.task import Task

    reach = Task.of("reach")
    assert quickstart_config().ppo_env_steps(1, reach) == (8_192, 73_728)
    inside = CycleConfig(task="reach", preset="paper", total_timesteps=4096,
                         value_warmup_steps=1000)
    assert inside.ppo_env_steps(1, reach) == (1024, 4096)  # whole rollouts of 256
