"""Best-checkpoint selection of a PPO run: what it scores, what it keeps, what the card says."""

from __future__ import annotations

import pytest

import irpo_data
from irpo_data.errors import InvalidData
from irpo_train.rollout import ActorSpec, record
from irpo_train.selection import BestCheckpoint
from irpo_train.train import evaluate_policy, train_bc_on, train_ppo_from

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
