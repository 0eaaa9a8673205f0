"""The reward's named terms on hand-built states (merge_rl.envs.reward; no SUMO)."""

import numpy as np
import pytest

from merge_rl.config import RewardConfig
from merge_rl.envs import reward
from merge_rl.envs.observation import LocalView


def view(local_speed, distance_m, merged):
    n = len(local_speed)
    return LocalView(
        ego=np.zeros((n, 3)),
        neighbours=np.zeros((n, 1, 4)),
        neighbour_mask=np.zeros((n, 1), bool),
        local_speed=np.array(local_speed),
        distance_m=np.array(distance_m),
        merged=np.array(merged),
    )


def test_merge_term_matches_paper_formula():
    # R_c = -((x - d)/d)^2 for x <= d, else 0; 0 once merged
    x = np.array([150.0, 100.0, 50.0, 0.0, 50.0])
    merged = np.array([False, False, False, False, True])
    np.testing.assert_allclose(reward.merge_term(x, merged, 100.0), [0.0, 0.0, -0.25, -1.0, 0.0])


def test_terms_weights_and_total_by_hand():
    cfg = RewardConfig(w_speed=2.0, w_merge=3.0, merge_threshold_m=100.0, collision_penalty=5.0)
    v = view([0.5, 0.8, 1.0], [50.0, 0.0, 200.0], [False, False, True])
    terms = reward.agent_terms(v, np.array([False, True, False]), cfg)
    assert set(terms) == set(reward.AGENT_TERMS)
    np.testing.assert_allclose(terms["speed"], [0.5, 0.8, 1.0])
    np.testing.assert_allclose(terms["merge"], [-0.25, -1.0, 0.0])
    np.testing.assert_allclose(terms["collision"], [0.0, 1.0, 0.0])
    w = reward.weighted_terms(terms, cfg)
    np.testing.assert_allclose(w["collision"], [0.0, -5.0, 0.0])
    # 2*0.5 + 3*-0.25 = 0.25; 2*0.8 + 3*-1 - 5 = -6.4; 2*1 = 2
    np.testing.assert_allclose(reward.total(terms, cfg), [0.25, -6.4, 2.0])


def test_paper_scenario_has_no_collision_term():
    cfg = RewardConfig(collision_penalty=0.0)
    terms = reward.agent_terms(view([0.5], [10.0], [False]), np.array([True]), cfg)
    assert reward.total(terms, cfg)[0] == pytest.approx(0.5 - 0.81)
