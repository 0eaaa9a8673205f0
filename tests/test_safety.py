"""The safety suite's CI subset: ten generated roads, two seeds, every rule of both action sets, each
shipped policy sampling and the random policy, at 1.0-1.2x each road's measured discharge, short
episodes: no collision, no error, every row counted by collision type. The full run (200 roads,
120 s) is ``experiments/safety.py``; its table is in ``docs/results/safety.md``."""

from __future__ import annotations

import pytest

from merge_rl.evaluation.safety import FACTOR_RANGE, markdown_table, safety_suite, suite_policies


@pytest.mark.slow
def test_no_collision_and_no_error_on_ten_generated_roads():
    roads, seeds = list(range(10)), [1000, 1001]
    rows, refusals = safety_suite(roads, seeds, episode_s=60.0, workers=2, discharge_s=(200.0, 100.0))
    assert len(refusals) <= 1, refusals  # a road the project cannot control is rare, and says why
    assert all(r["reason"] for r in refusals)
    measured = len(roads) - len(refusals)
    assert len(rows) == measured * len(seeds) * len(suite_policies())
    assert [r for r in rows if r["error"]] == []
    assert sum(r["collisions"] for r in rows) == 0
    assert all(r["lane_collisions"] == 0 and r["junction_collisions"] == 0 for r in rows)
    assert all(FACTOR_RANGE[0] <= r["factor"] <= FACTOR_RANGE[1] for r in rows)
    assert all(r["discharge_vph"] > 500 and r["vehicles_departed"] > 0 for r in rows)
    table = markdown_table(rows, refusals)
    assert "trained_sampled:cooperative_mappo" in table and "junction" in table


def test_the_suite_runs_every_rule_of_each_action_set_and_each_shipped_policy():
    pairs = suite_policies()
    assert ("default", "lc2013") in pairs and ("cooperative", "courtesy") in pairs
    assert ("default", "random") in pairs and ("cooperative", "random") in pairs
    assert {p for _, p in pairs if p.startswith("trained_sampled:")} == {
        "trained_sampled:poca",
        "trained_sampled:cooperative",
        "trained_sampled:cooperative_mappo",
        "trained_sampled:cooperative_ippo",
    }
