"""One policy on many roads (merge_rl.evaluation.road_suite): the ratios to lc2013 and one real case."""

from __future__ import annotations

import dataclasses

import pytest

from merge_rl.evaluation.evaluate import compose_eval, policy_env
from merge_rl.evaluation.road_suite import Case, markdown, preset_road, run_case, summary


def _row(road, kind, policy, seed, delay, collisions=0.0):
    return {
        "road": road,
        "kind": kind,
        "policy": policy,
        "seed": seed,
        "mean_delay_s": delay,
        "collisions": collisions,
        "error": "",
    }


def test_ratios_are_on_the_seeds_both_sides_ran_and_the_median_is_over_held_out_roads():
    rows = [
        _row("a", "held_out", "lc2013", 1, 10.0),
        _row("a", "held_out", "lc2013", 2, 20.0),
        _row("a", "held_out", "p", 1, 12.0),
        _row("a", "held_out", "p", 2, 18.0),
        _row("b", "held_out", "lc2013", 1, 10.0),
        _row("b", "held_out", "p", 1, 20.0, collisions=1.0),
        _row("b", "held_out", "p", 2, 99.0),  # no lc2013 row on seed 2: not compared
        _row("c", "held_out", "lc2013", 1, 10.0),
        _row("c", "held_out", "p", 1, 5.0),
        _row("lane_drop", "preset", "lc2013", 1, 4.0),
        _row("lane_drop", "preset", "p", 1, 8.0),
        {**_row("a", "held_out", "p", 3, ""), "error": "SumoError: boom"},
    ]
    table, per_policy = summary(rows)
    ratio = {(t["road"], t["policy"]): t["ratio"] for t in table}
    assert ratio["a", "p"] == pytest.approx(1.0) and ratio["b", "p"] == pytest.approx(2.0)
    assert ratio["c", "p"] == pytest.approx(0.5) and ratio["lane_drop", "p"] == pytest.approx(2.0)
    assert per_policy["p"]["held_out_roads"] == 3
    assert per_policy["p"]["median_ratio"] == pytest.approx(1.0)  # the preset is not a held-out road
    assert per_policy["p"]["worst_ratio"] == pytest.approx(2.0) and per_policy["p"]["collisions"] == 1.0
    text = markdown(table, per_policy)
    assert "| lane_drop | " in text and "8.0 (2.00)" in text


def test_a_case_on_the_real_sumo_is_a_row_and_a_crash_is_a_row_too():
    over = (*preset_road("lane_drop", "sumo_off_merging"), "env.episode_s=30")
    row = run_case(Case("lane_drop", "preset", over, "lc2013", 1000, 3030.0))
    assert row["error"] == "" and row["vehicles_departed"] > 0
    bad = run_case(Case("lane_drop", "preset", over, "general=/no/such/run", 1000, 3030.0))
    assert bad["error"] and bad["policy"] == "general"


def test_a_trained_policy_gets_slots_for_every_av_of_the_evaluated_road():
    env = compose_eval(["scenario=cooperative", "env.max_agents=96"]).env
    trained = dataclasses.replace(env, max_agents=16)
    assert policy_env("trained_sampled", "high", env, trained).max_agents == 96
    assert policy_env("trained_sampled", "high", dataclasses.replace(env, max_agents=8), trained).max_agents == 16


def test_a_recorded_discharge_is_read_not_measured_again(tmp_path):
    from merge_rl.evaluation.road_suite import known_discharge

    path = tmp_path / "discharge.csv"
    path.write_text("road,discharge_vph,refused\n501,5568.0,\n502,4680.0,\n")
    assert known_discharge(502, path) == 4680.0
