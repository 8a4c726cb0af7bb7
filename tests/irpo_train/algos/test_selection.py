"""Best-checkpoint selection of a PPO run: what it scores, what it keeps, what the card says."""

from __future__ import annotations

import pytest

import irpo_data
from irpo_data.base.errors import InvalidData
from irpo_train.algos.selection import BestCheckpoint
from irpo_train.loop.train import evaluate_policy, train_bc_on, train_ppo_from
from irpo_train.rollouts.rollout import ActorSpec, record

GOALS = "keys:" + ",".join(str(k) for k in range(1000, 4096, 300))
SCORED = "keys:1300,2200,3100"


@pytest.fixture(scope="module")
def bc_policy(tmp_path_factory):
    store = irpo_data.init_store(tmp_path_factory.mktemp("select") / "store")
    version, _ = record(store, "reach", ActorSpec("demonstrator", "pid", "demonstrator:pid"),
                        GOALS, op="demos")
    return store, train_bc_on(store, version.id, "reach", epochs=5).id


def test_the_kept_policy_is_the_best_scored_checkpoint(bc_policy):
    store, bc = bc_policy
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1536,
                          value_warmup_steps=256,
                          learning_rate=1e-3, select_every=512, select_goals=SCORED)
    selection = star.card["selection"]
    curve = selection["curve"]
    # scored once PPO starts (π_k^0 after the warm-up), then every 512 steps, and at the end
    assert [p["timesteps"] for p in curve] == [256, 768, 1280, 1536]
    best = max(curve, key=lambda p: (p["return_mean"], p["success_rate"]))
    assert selection["chosen_timesteps"] == best["timesteps"]
    # the stored weights score exactly the chosen checkpoint's return on those goals
    again = evaluate_policy(store, star.id, "reach", SCORED)
    assert again["return_mean"] == best["return_mean"]
    assert again["success_rate"] == best["success_rate"]


def test_without_selection_the_card_says_so(bc_policy):
    store, bc = bc_policy
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=512,
                          value_warmup_steps=256)
    assert star.card["selection"] is None


def test_selection_needs_a_positive_interval():
    with pytest.raises(InvalidData, match="every >= 1"):
        BestCheckpoint("reach", 0)


def test_every_curve_point_has_the_record_and_agrees_with_a_direct_evaluation(bc_policy):
    import numpy as np

    from irpo_train.algos.selection import CURVE_FIELDS, policy_statistics, probe_states
    from irpo_train.policy.policy_io import load_policy

    store, bc = bc_policy
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1536,
                          value_warmup_steps=256, learning_rate=1e-3, select_every=512,
                          select_goals=SCORED)
    selection = star.card["selection"]
    for point in selection["curve"]:
        assert set(CURVE_FIELDS) <= set(point)
        assert len(point["kl_to_ref_per_dim"]) == 3
        assert np.isclose(np.mean(point["kl_to_ref_per_dim"]), point["kl_to_ref"])
        assert point["kl_coef"] == 0.1 and point["sigma_median"] > 0
    first, chosen = selection["curve"][0], next(
        p for p in selection["curve"] if p["timesteps"] == selection["chosen_timesteps"])
    again = evaluate_policy(store, star.id, "reach", SCORED)
    assert (again["return_mean"], again["success_rate"], again["length_mean"],
            again["failure_rate"]) == (chosen["return_mean"], chosen["success_rate"],
                                       chosen["length_mean"], chosen["failure_rate"])
    # σ, |μ| and the KL on the probe states (π^0's episodes on the scored goals) of the kept
    # weights, measured again outside the run
    from irpo_data.task.card import load_task
    from irpo_train.rollouts.rollout import PolicyActor, run_goals
    from irpo_train.task.task import choose_goals
    from irpo_train.tasks import make_env

    start = load_policy(store.policies.get(bc).folder)
    card, env = load_task("reach"), make_env("reach")
    keys = choose_goals(card, SCORED, 0)
    probe = probe_states([ep for _, ep in run_goals(env, PolicyActor(start), card, keys, 0)])
    env.close()
    kept = load_policy(star.folder)

    class Model:  # what policy_statistics reads of a KLPPO
        policy, ref_policy = kept, start

        @staticmethod
        def current_kl_coef():
            return 0.1

    stats = policy_statistics(Model, probe)
    for key in ("sigma_median", "mu_abs_mean", "kl_to_ref", "entropy"):
        assert np.isclose(stats[key], chosen[key], rtol=1e-4, atol=1e-6), key
    assert first["kl_to_ref"] == pytest.approx(0.0, abs=1e-6)  # π^0 itself, after warm-up


def test_plot_curves_refuses_a_policy_without_a_curve(bc_policy, tmp_path):
    from irpo_data.views.plots import plot_policy_curves

    store, bc = bc_policy
    with pytest.raises(InvalidData, match="has no learning curve: a BC policy"):
        plot_policy_curves(store, [bc], tmp_path / "c.png")
    train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=512,
                   value_warmup_steps=256, name="no_curve")
    with pytest.raises(InvalidData, match="no_curve has no learning curve: trained without"):
        plot_policy_curves(store, ["no_curve"], tmp_path / "c.png")
    assert not (tmp_path / "c.png").exists()


def test_selection_never_returns_a_policy_scored_below_pi0_and_says_when_it_kept_it(bc_policy):
    store, bc = bc_policy
    heard: list[str] = []
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1536,
                          value_warmup_steps=256, learning_rate=0.05, lr_schedule="constant",
                          select_every=512, select_goals=SCORED, notify=heard.append)
    selection = star.card["selection"]
    start = selection["curve"][0]
    kept = next(p for p in selection["curve"] if p["timesteps"] == selection["chosen_timesteps"])
    assert (kept["return_mean"], kept["success_rate"]) >= (start["return_mean"],
                                                            start["success_rate"])
    assert selection["kept_start"] == (kept is start)
    assert selection["kept_start"]  # lr 0.05 wrecks every update: π^0 is kept
    assert any("no checkpoint scored above π^0" in m for m in heard) == selection["kept_start"]


def test_selection_says_what_the_kept_checkpoint_gained_over_pi0(bc_policy):
    """A checkpoint above π^0: the run's one line names π^0's and π*'s scores on the
    selection goals, as the card's curve holds them."""
    store, bc = bc_policy
    heard: list[str] = []
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1536,
                          value_warmup_steps=256, learning_rate=3e-4, select_every=512,
                          select_goals=SCORED, notify=heard.append)
    selection = star.card["selection"]
    assert not selection["kept_start"]  # at lr 3e-4 the checkpoint at 768 steps beats π^0
    start = selection["curve"][0]
    kept = next(p for p in selection["curve"] if p["timesteps"] == selection["chosen_timesteps"])
    line = (f"π^0 → π* on the 3 selection goals: success {start['success_rate']:.3f} → "
            f"{kept['success_rate']:.3f}, return {start['return_mean']:.2f} → "
            f"{kept['return_mean']:.2f} (the checkpoint at {kept['timesteps']:,} env steps)")
    assert line in heard and not any("no checkpoint scored above" in m for m in heard)


def test_scores_in_worker_processes_equal_the_scores_in_this_process(bc_policy):
    import torch

    from irpo_train.policy.policy_io import load_policy

    store, bc = bc_policy
    runs = [train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1024,
                           value_warmup_steps=256, learning_rate=1e-3, select_every=512,
                           select_goals=SCORED, select_workers=workers)
            for workers in (1, 2)]
    one, two = (r.card["selection"] for r in runs)
    assert len(one["curve"]) == 3 and one["curve"] == two["curve"]
    assert one["chosen_timesteps"] == two["chosen_timesteps"]
    weights = [load_policy(r.folder).state_dict() for r in runs]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_scoring_workers_out_of_range_are_refused():
    with pytest.raises(InvalidData, match="--workers must be between 1"):
        BestCheckpoint("reach", 512, workers=0)


def test_the_rank_orders_return_and_success_as_named():
    from irpo_train.algos.selection import selection_score

    steady = {"return_mean": -30.0, "success_rate": 0.9}   # succeeds more, slower
    quick = {"return_mean": -20.0, "success_rate": 0.6}    # higher return, fails more
    assert selection_score(quick, "return") > selection_score(steady, "return")
    assert selection_score(steady, "success") > selection_score(quick, "success")
    tie = {"return_mean": -25.0, "success_rate": 0.9}
    assert selection_score(tie, "success") > selection_score(steady, "success")
    assert selection_score({"return_mean": float("nan"), "success_rate": None},
                           "return") == (float("-inf"), 0.0)


def test_selection_by_success_keeps_the_best_success_rate_and_the_card_says_so(bc_policy):
    store, bc = bc_policy
    star = train_ppo_from(store, bc, "reach", preset="paper", total_timesteps=1536,
                          value_warmup_steps=256, learning_rate=1e-3, select_every=512,
                          select_goals=SCORED, select_by="success")
    selection = star.card["selection"]
    assert selection["rank"] == "success" and selection["rule"].startswith("best success rate")
    best = max(selection["curve"], key=lambda p: (p["success_rate"], p["return_mean"]))
    assert selection["chosen_timesteps"] == best["timesteps"]


def test_a_bad_rank_is_refused(tmp_path, monkeypatch):
    from irpo_train.task.task import Task

    refusal = "selection's rank must be one of return, success, not 'length'"
    with pytest.raises(InvalidData, match=refusal):
        BestCheckpoint("reach", 512, rank="length")
    card = Task.of("reach").raw
    monkeypatch.setitem(card, "ppo", {**card["ppo"], "select_by": "speed"})
    with pytest.raises(InvalidData, match="select_by must be one of return, success"):
        Task.of("reach").ppo_config()


def test_attitude_selects_by_success_and_charges_failures_as_the_authors_code_does():
    from irpo_train.task.task import Task

    attitude = Task.of("attitude")
    assert attitude.selection_rank == "success" and Task.of("reach").selection_rank == "return"
    assert [attitude.ppo_config(p).failure_penalty for p in ("tuned", "authors", "paper")] == \
        [-1.0, -1.0, None]
