"""The general observation (``env.observation=general``): the same state reads the same on every road."""

from __future__ import annotations

import numpy as np
import pytest

from merge_rl.envs.observation import (
    DISTANCE_SCALE_M,
    EGO_DIM,
    GENERAL_EGO,
    SPEED_SCALE_MPS,
    ObservationParams,
    general_view,
    leader_follower_view,
)
from merge_rl.observation_registry import OBSERVATIONS

COL = {name: EGO_DIM + i for i, name in enumerate(GENERAL_EGO)}


def _params(limit: float, approach: float) -> ObservationParams:
    return ObservationParams(
        neighbour_range_m=100.0, max_neighbours=4, speed_limit_mps=limit, approach_length_m=approach
    )


def _state():
    # vehicle 0: an AV on the merging lane 0, 120 m before its merge point at 400 m; vehicle 1 beside it, 20 m ahead
    return dict(
        x=np.array([280.0, 300.0, 250.0]),
        speed=np.array([20.0, 24.0, 22.0]),
        lane=np.array([0, 1, 1]),
        is_av=np.array([True, False, True]),
        agents=np.array([0, 2]),
        merged=np.array([False, True, True]),
        merge_s=np.array([400.0, 400.0, 400.0]),
        adjacent=np.array([1, 0, 0]),
        stop_s=np.array([400.0, 400.0, 400.0]),
        lanes_left=np.array([1, 0, 0]),
        lanes_right=np.array([0, 1, 1]),
    )


ROAD_KEYS = ("merged", "merge_s", "adjacent", "stop_s", "lanes_left", "lanes_right")


def _view(s, p):
    return general_view(s["x"], s["speed"], s["lane"], s["is_av"], s["agents"], p, **{k: s[k] for k in ROAD_KEYS})


def test_registered_with_its_sizes_and_road_arrays():
    entry = OBSERVATIONS["general"]
    assert entry.ego_dim == EGO_DIM + len(GENERAL_EGO)
    assert entry.speed_scale_mps == SPEED_SCALE_MPS
    assert set(entry.road_keywords) == {"stop_s", "lanes_left", "lanes_right"}


def test_the_same_state_reads_the_same_on_roads_of_other_limits_and_lengths():
    s = _state()
    a, b = _view(s, _params(25.0, 300.0)), _view(s, _params(33.0, 150.0))
    same = [c for c in range(a.ego.shape[1]) if c != COL["speed_limit"]]
    np.testing.assert_array_equal(a.ego[:, same], b.ego[:, same])
    np.testing.assert_array_equal(a.neighbours, b.neighbours)
    assert a.ego[0, COL["speed_limit"]] == pytest.approx(25.0 / SPEED_SCALE_MPS)
    assert b.ego[0, COL["speed_limit"]] == pytest.approx(33.0 / SPEED_SCALE_MPS)
    # the paper's views divide by the road's limit and approach: there the two roads read differently
    lf = [
        leader_follower_view(
            s["x"],
            s["speed"],
            s["lane"],
            s["is_av"],
            s["agents"],
            p,
            merged=s["merged"],
            merge_s=s["merge_s"],
            adjacent=s["adjacent"],
        )
        for p in (_params(25.0, 300.0), _params(33.0, 150.0))
    ]
    assert not np.array_equal(lf[0].ego, lf[1].ego)


def test_ego_columns_in_metres_seconds_and_lanes():
    s = _state()
    v = _view(s, _params(25.0, 300.0))
    ego = v.ego[0]
    assert ego[0] == pytest.approx(20.0 / SPEED_SCALE_MPS)
    assert ego[1] == pytest.approx(120.0 / DISTANCE_SCALE_M)
    assert ego[2] == 0.0  # must still merge
    assert ego[COL["stop_distance"]] == pytest.approx(120.0 / DISTANCE_SCALE_M)
    assert ego[COL["joins"]] == 0.0  # the lane ends at its merge point
    assert ego[COL["lanes_left"]] == pytest.approx(0.25) and ego[COL["lanes_right"]] == 0.0
    assert ego[COL["time_to_merge"]] == pytest.approx(120.0 / 20.0 / 30.0)
    assert v.ego[1, 2] == 1.0 and v.ego[1, COL["lanes_right"]] == pytest.approx(0.25)
    # the reward's local speed stays over the road's own limit
    lf = leader_follower_view(
        s["x"],
        s["speed"],
        s["lane"],
        s["is_av"],
        s["agents"],
        _params(25.0, 300.0),
        merged=s["merged"],
        merge_s=s["merge_s"],
        adjacent=s["adjacent"],
    )
    np.testing.assert_allclose(v.local_speed, lf.local_speed, rtol=1e-6)


def test_a_lane_that_joins_through_a_junction_says_so():
    s = _state()
    s["stop_s"] = np.array([380.0, 400.0, 400.0])  # it queues at a stop line 20 m before the merge point
    v = _view(s, _params(25.0, 300.0))
    assert v.ego[0, COL["joins"]] == 1.0
    assert v.ego[0, COL["stop_distance"]] == pytest.approx(100.0 / DISTANCE_SCALE_M)
    assert v.ego[1, COL["joins"]] == 0.0  # merged: nothing to join


def test_no_agents():
    s = _state()
    v = general_view(s["x"], s["speed"], s["lane"], s["is_av"], np.zeros(0, int), _params(25.0, 300.0))
    assert v.ego.shape == (0, EGO_DIM + len(GENERAL_EGO))


def test_the_registry_carries_the_scales_the_general_view_divides_by():
    # what a reader of the ego columns (the behaviour probe) multiplies by to get metres and m/s back;
    # the paper's views leave it to the road (its approach length) and the env (its speed limit)
    general = OBSERVATIONS["general"]
    assert (general.distance_scale_m, general.speed_scale_mps) == (DISTANCE_SCALE_M, SPEED_SCALE_MPS)
    x, speed, lane, is_av, merged, merge_s = (np.asarray(v) for v in ([280.0], [10.0], [0], [True], [False], [400.0]))
    view = general_view(
        x,
        speed,
        lane,
        is_av,
        np.array([0]),
        _params(30.0, 300.0),
        False,
        merged=merged,
        merge_s=merge_s,
        adjacent=np.array([1]),
        stop_s=np.array([400.0]),
        lanes_left=np.array([1]),
        lanes_right=np.array([0]),
    )
    assert view.ego[0, 1] * general.distance_scale_m == pytest.approx(120.0)
    assert view.ego[0, 0] * general.speed_scale_mps == pytest.approx(10.0)
    assert OBSERVATIONS["local"].distance_scale_m is None and OBSERVATIONS["leader_follower"].distance_scale_m is None
