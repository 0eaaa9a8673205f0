import numpy as np
import pytest

from merge_rl.config import RewardConfig
from merge_rl.envs import reward
from merge_rl.envs.observation import ObservationParams, local_view, target_lane_gaps

P = ObservationParams(neighbour_range_m=10.0, max_neighbours=2, speed_limit_mps=20.0, approach_length_m=300.0)


def test_local_view_hand_computed():
    # vehicles: 0 = ego AV on the right lane at x=250, 10 m/s; 1 = HDV left lane x=256, 14 m/s;
    # 2 = AV right lane x=242, 8 m/s; 3 = far vehicle x=280 (out of the 10 m range); 4 = x=259 left lane
    x = [250.0, 256.0, 242.0, 280.0, 259.0]
    v = [10.0, 14.0, 8.0, 20.0, 12.0]
    lane = [0, 1, 0, 1, 1]
    av = [True, False, True, False, False]
    view = local_view(x, v, lane, av, [0], P)
    np.testing.assert_allclose(view.ego[0], [10 / 20, 50 / 300, 0.0])
    # K = 2 nearest in range: vehicle 1 (|dx| = 6) then 2 (|dx| = 8); vehicle 4 (|dx| = 9) is cut by K
    np.testing.assert_allclose(view.neighbours[0, 0], [6 / 10, 4 / 20, 1, 0])
    np.testing.assert_allclose(view.neighbours[0, 1], [-8 / 10, -2 / 20, 0, 1])
    assert view.neighbour_mask.tolist() == [[True, True]]
    # R_s over ego + everyone within range (1, 2, 4): (10 + 14 + 8 + 12) / 4 / 20
    assert view.local_speed[0] == pytest.approx(44 / 4 / 20)
    assert view.distance_m[0] == pytest.approx(50.0) and not view.merged[0]
    # x = 50 <= d = 100: R_c = -((50 - 100)/100)^2 = -0.25
    cfg = RewardConfig(w_speed=1.0, w_merge=2.0, merge_threshold_m=100.0)
    terms = reward.agent_terms(view, np.array([False]), cfg)
    assert terms["merge"][0] == pytest.approx(-0.25)
    assert reward.total(terms, cfg)[0] == pytest.approx(0.55 + 2.0 * -0.25)


def test_local_view_alone_and_merged():
    view = local_view([310.0], [20.0], [1], [True], [0], P)
    np.testing.assert_allclose(view.ego[0], [1.0, 0.0, 1.0])
    assert not view.neighbour_mask.any() and (view.neighbours == 0).all()
    assert view.local_speed[0] == pytest.approx(1.0) and view.merged[0]
    assert reward.agent_terms(view, np.array([False]), RewardConfig())["merge"][0] == 0.0


def test_target_lane_gaps_hand_computed():
    # ego right lane x=100 at 10 m/s; lead in the target lane x=125 (gap 20 m -> 2 s at ego speed);
    # lag x=90 at 20 m/s (gap 10 - 5 = 5 m -> 0.25 s)
    gaps = target_lane_gaps([100.0, 125.0, 90.0], [10.0, 15.0, 20.0], [0, 1, 1], [0])
    np.testing.assert_allclose(gaps[0], [2.0, 0.25])
    # no vehicle in the target lane: both capped
    np.testing.assert_allclose(target_lane_gaps([0.0], [5.0], [0], [0], cap_s=7.0)[0], [7.0, 7.0])


def test_the_registry_names_the_built_in_views_and_the_env_module_registers_into_it():
    from merge_rl import observation_registry
    from merge_rl.envs import observation

    assert observation_registry.OBSERVATIONS["local"].view is observation.local_view
    assert observation_registry.OBSERVATIONS["leader_follower"].view is observation.leader_follower_view
    assert observation.OBSERVATIONS is observation_registry.OBSERVATIONS  # one registry, two doors
    entry = observation.register_observation("test_plain", observation.local_view, min_neighbours=2, needs="x")
    try:
        assert observation_registry.OBSERVATIONS["test_plain"] is entry and entry.view is observation.local_view
    finally:
        observation_registry.OBSERVATIONS.pop("test_plain")
