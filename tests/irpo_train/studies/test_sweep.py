"""A sweep's grid, names, refusals and table, without running its runs (test_ray runs one)."""

from __future__ import annotations

import pytest

from irpo_data.base.errors import InvalidData
from irpo_train.studies.sweep import SweepConfig, SweepFailed, SweepResult, fixed_steps


def test_the_grid_is_seeds_then_lambdas_then_arms_each_named_by_the_sweep():
    config = SweepConfig(seeds=[0, 1], lambdas=[0.01, 1e-5], name="s")
    assert [p.name for p in config.points()] == [
        "s-irpo-s0-l0.01", "s-fixed-s0-l0.01", "s-irpo-s0-l1e-05", "s-fixed-s0-l1e-05",
        "s-irpo-s1-l0.01", "s-fixed-s1-l0.01", "s-irpo-s1-l1e-05", "s-fixed-s1-l1e-05"]
    point = config.points()[2]
    assert point.cycle_config().kl_coef == [1e-5] and point.cycle_config().seed == 0


def test_the_default_name_is_a_key_of_what_changes_the_numbers():
    base = SweepConfig(seeds=[0], lambdas=[0.1])
    same = SweepConfig(seeds=[0, 1], lambdas=[0.1, 0.3], arms=["fixed"], workers=4)
    other = SweepConfig(seeds=[0], lambdas=[0.1], ppo_steps=1000)
    assert base.prefix() == same.prefix() != other.prefix()
    assert base.prefix().startswith("sweep-")


def test_the_fixed_arm_spends_the_cycles_ppo_steps_and_its_extra_warmups():
    inside = SweepConfig(iterations=3, ppo_steps=1000, preset="paper", value_warmup_steps=256)
    assert fixed_steps(inside.points()[1]) == 3000  # warm-up inside each budget
    separate = SweepConfig(iterations=3, ppo_steps=4096, preset="authors",
                           value_warmup_steps=2048)  # 8 envs × 256: one rollout of warm-up
    assert fixed_steps(separate.points()[1]) == 3 * 4096 + 2 * 2048


@pytest.mark.parametrize("changes, message", [
    ({"arms": ["irpo", "irpo"]}, "--arms takes irpo and/or fixed"),
    ({"arms": []}, "--arms takes"),
    ({"seeds": []}, "--seeds needs one or more values"),
    ({"lambdas": [0.1, 0.1]}, "--lambdas needs one or more values, each once"),
    ({"seeds": [-1]}, "--seeds must be whole numbers"),
    ({"name": "1x"}, "cannot prefix run names"),
    ({"lambdas": [float("nan")]}, "λ must be a finite number"),
    ({"goals": "nowhere"}, "bad --goals"),
])
def test_a_grid_that_cannot_run_is_refused_before_any_run(changes, message):
    with pytest.raises(InvalidData, match=message):
        SweepConfig(**changes).check()


def test_the_table_has_a_row_per_run_then_the_mean_over_seeds():
    def irpo(seed, ret):
        return {"arm": "irpo", "seed": seed, "lambda": 0.1, "name": f"s-irpo-s{seed}",
                "ppo_env_steps": 100, "part": "irpo",
                "records": [{}, {"ppo_success": 1.0, "ppo_return": ret, "ppo_length": 5.0}]}

    def fixed(seed, ret):
        return {"arm": "fixed", "seed": seed, "lambda": 0.1, "name": f"s-fixed-s{seed}",
                "ppo_env_steps": 100, "part": "fixed",
                "metrics": {"success_rate": 0.5, "return_mean": ret, "length_mean": 9.0}}

    result = SweepResult([irpo(0, -4.0), fixed(0, -9.0), irpo(1, -6.0), fixed(1, -11.0)], "s")
    rows = result.rows()
    assert [(r["arm"], r["seed"], r["return"]) for r in rows] == [
        ("irpo", "0", -4.0), ("fixed", "0", -9.0), ("irpo", "1", -6.0), ("fixed", "1", -11.0),
        ("irpo", "mean of 2", -5.0), ("fixed", "mean of 2", -10.0)]
    result.raise_if_failed()  # nothing failed
    lost = {"arm": "fixed", "seed": 2, "lambda": 0.1, "name": "s-fixed-s2", "error": "gone"}
    failed = SweepResult([irpo(0, -4.0), lost], "s")
    assert [r["error"] for r in failed.rows()] == [None, "gone"]
    with pytest.raises(SweepFailed, match="1 of 2 runs failed .*s-fixed-s2: gone"):
        failed.raise_if_failed()
