"""Local observation of each AV (paper, Sec. II), vectorised with numpy. No SUMO here.

Inputs describe every vehicle on the road at one decision step (length-V arrays):
``x`` the route coordinate ``s`` of its front [m] (:mod:`merge_rl.scenario.road`), ``speed``
[m/s], ``lane`` its lateral lane (0 = the rightmost), ``is_av``; ``agents`` indexes the
controlled AVs (length A). What the road says of each vehicle's lane comes as keywords:
``merged`` (on a lane that need not merge), ``merge_s`` (the merge point it drives toward),
``adjacent`` (the lateral lane that its merge targets, or that mergers come from). Left out, they
are the lane-drop road's: lane 0 ends at ``approach_length_m``, lane 1 continues.

Observation (normalised):
- ego ``[A, 3]``: speed / v_max, distance to the merge point / approach length (clipped to
  [0, 1]), merged flag (1 once on a lane that need not merge).
- neighbours ``[A, K, 4]`` for the K nearest vehicles with |dx| <= range: dx / range,
  (v_j - v_i) / v_max, lane_j - lane_i, is_av; padded, with mask ``[A, K]``.

With ``env.merge_broadcast_m`` > 0 the env appends to ego the merge area's mean speed / v_max
(:func:`merge_area_speed`), the same for every AV: what an AV far upstream cannot see itself.

Also per agent, for the reward (:mod:`merge_rl.envs.reward`): ``local_speed``, the mean speed /
v_max of the ego and every vehicle within range, its distance to the merge point and merged flag.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from merge_rl.observation_registry import (  # noqa: F401 - re-exported: register here, read by the config
    EGO_DIM,
    EGO_DISTANCE,
    EGO_MERGED,
    EGO_SPEED,
    GENERAL_DISTANCE_SCALE_M,
    GENERAL_SPEED_SCALE_MPS,
    LEADER_FOLLOWER,
    NB_AV,
    NB_DLANE,
    NB_DV,
    NB_DX,
    NEIGHBOUR_DIM,
    OBSERVATIONS,
    Observation,
    register_observation,
)


@dataclass(frozen=True)
class ObservationParams:
    neighbour_range_m: float
    max_neighbours: int
    speed_limit_mps: float
    approach_length_m: float


@dataclass
class LocalView:
    ego: np.ndarray  # [A, 3] float32
    neighbours: np.ndarray  # [A, K, 4] float32
    neighbour_mask: np.ndarray  # [A, K] bool
    local_speed: np.ndarray  # [A] mean speed / v_max of the ego and every vehicle within range
    distance_m: np.ndarray  # [A] distance to the merge point (0 past it)
    merged: np.ndarray  # [A] bool: in the continuing lane
    target_gaps: np.ndarray | None = None  # [A, 2] lead/lag headways [s], see target_lane_gaps


def _road_keywords(lane, p: ObservationParams, merged, merge_s, adjacent):
    """The road's per-vehicle arrays, defaulting to the lane-drop road's (module docstring)."""
    merged = lane == 1 if merged is None else np.asarray(merged, dtype=bool)
    merge_s = np.full(len(lane), p.approach_length_m) if merge_s is None else np.asarray(merge_s, np.float64)
    adjacent = 1 - lane if adjacent is None else np.asarray(adjacent, dtype=np.int64)
    return merged, merge_s, adjacent


def local_view(
    x,
    speed,
    lane,
    is_av,
    agents,
    p: ObservationParams,
    with_gaps: bool = False,
    *,
    merged=None,
    merge_s=None,
    adjacent=None,
) -> LocalView:
    x = np.asarray(x, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    lane = np.asarray(lane, dtype=np.int64)
    agents = np.asarray(agents, dtype=np.int64)
    merged_v, merge_v, adjacent_v = _road_keywords(lane, p, merged, merge_s, adjacent)
    A, K = len(agents), p.max_neighbours
    ego = np.zeros((A, EGO_DIM), np.float32)
    nb = np.zeros((A, K, NEIGHBOUR_DIM), np.float32)
    nmask = np.zeros((A, K), bool)
    if A == 0:
        empty = np.zeros(0)
        return LocalView(ego, nb, nmask, empty, empty, empty.astype(bool), np.zeros((0, 2), np.float32))

    xa, va, la = x[agents], speed[agents], lane[agents]
    dist = np.maximum(merge_v[agents] - xa, 0.0)
    merged = merged_v[agents]
    ego[:, EGO_SPEED] = va / p.speed_limit_mps
    ego[:, EGO_DISTANCE] = np.minimum(dist / p.approach_length_m, 1.0)
    ego[:, EGO_MERGED] = merged

    dx = x[None, :] - xa[:, None]  # [A, V]
    adx = np.abs(dx)
    in_range = adx <= p.neighbour_range_m
    in_range[np.arange(A), agents] = False
    # mean normalised speed over the ego and everyone in range (the reward's R_s)
    local_speed = (va + (in_range * speed).sum(1)) / (1 + in_range.sum(1)) / p.speed_limit_mps

    # K nearest in range
    key = np.where(in_range, adx, np.inf)
    k = min(K, key.shape[1])
    order = np.argsort(key, axis=1, kind="stable")[:, :k]  # [A, k]
    rows = np.arange(A)[:, None]
    valid = np.isfinite(key[rows, order])
    nmask[:, :k] = valid
    feats = nb[:, :k]
    feats[..., NB_DX] = dx[rows, order] / p.neighbour_range_m
    feats[..., NB_DV] = (speed[order] - va[:, None]) / p.speed_limit_mps
    feats[..., NB_DLANE] = lane[order] - la[:, None]
    feats[..., NB_AV] = np.asarray(is_av, bool)[order]
    feats[~valid] = 0.0

    if with_gaps:  # in the lane a merge targets (own lane once merged)
        target = np.where(merged, la, adjacent_v[agents])
        gaps = _gaps(dx, lane[None, :] == target[:, None], agents, speed, va)
    else:
        gaps = None
    return LocalView(ego, nb, nmask, local_speed, dist, merged, gaps)


#: the first metres of the downstream lane that count as the merge area
MERGE_AREA_DOWNSTREAM_M = 50.0


def merge_area_speed(x, speed, merge_points, window_m: float, speed_limit_mps: float) -> float:
    """Mean speed / v_max of the vehicles whose front is within ``window_m`` before a merge point
    (a number or several) or :data:`MERGE_AREA_DOWNSTREAM_M` after it (every lane); 1.0 when there
    are none (free road)."""
    x, speed = np.asarray(x, dtype=np.float64), np.asarray(speed, dtype=np.float64)
    near = np.zeros(len(x), dtype=bool)
    for m in np.atleast_1d(merge_points):
        near |= (x >= m - window_m) & (x <= m + MERGE_AREA_DOWNSTREAM_M)
    return float(speed[near].mean() / speed_limit_mps) if near.any() else 1.0


def target_lane_gaps(x, speed, lane, agents, vehicle_length_m: float = 5.0, cap_s: float = 10.0) -> np.ndarray:
    """Time headways [s] to the lead and lag vehicle in the continuing lane, ``[A, 2]``.

    Lead: (x_lead - length - x_ego) / v_ego; lag: (x_ego - length - x_lag) / v_lag; speeds
    floored at 0.1 m/s, overlaps give 0, a missing vehicle or a headway over ``cap_s`` gives
    ``cap_s``. Used by the gap-acceptance rule, not by the learned policy.
    """
    x = np.asarray(x, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    agents = np.asarray(agents, dtype=np.int64)
    if len(agents) == 0:
        return np.zeros((0, 2), np.float32)
    dx = x[None, :] - x[agents][:, None]
    return _gaps(dx, np.asarray(lane) == 1, agents, speed, speed[agents], vehicle_length_m, cap_s)


def _gaps(dx, target, agents, speed, v_ego, vehicle_length_m: float = 5.0, cap_s: float = 10.0) -> np.ndarray:
    rows = np.arange(len(agents))
    d = np.where(target, dx, np.nan)  # [A, V], only vehicles in the continuing lane
    d[rows, agents] = np.nan
    ahead = np.where(d > 0, d, np.inf)  # nan compares False
    behind = np.where(d <= 0, -d, np.inf)
    j_lead, j_lag = ahead.argmin(1), behind.argmin(1)
    out = np.empty((len(agents), 2), np.float32)  # inf (none there) ends up capped
    out[:, 0] = np.maximum(ahead[rows, j_lead] - vehicle_length_m, 0) / np.maximum(v_ego, 0.1)
    out[:, 1] = np.maximum(behind[rows, j_lag] - vehicle_length_m, 0) / np.maximum(speed[j_lag], 0.1)
    return np.minimum(out, cap_s, out=out)


def leader_follower_view(
    x,
    speed,
    lane,
    is_av,
    agents,
    p: ObservationParams,
    with_gaps: bool = False,
    vehicle_length_m: float = 5.0,
    *,
    merged=None,
    merge_s=None,
    adjacent=None,
) -> LocalView:
    """What cooperation needs (``env.actions=cooperative``): the ego and reward pieces of
    :func:`local_view`, with the neighbour set replaced by the leader and the follower in the own
    and in the adjacent lane (:data:`LEADER_FOLLOWER`, in that order, rows 0-3 of K >= 4), each
    within ``neighbour_range_m``: bumper gap / range (signed: + ahead, - behind),
    (v_j - v_i) / v_max, lane_j - lane_i, is_av; a missing one is masked out. The adjacent lane
    is the road's (``adjacent``): the one a merge targets, or the one mergers come from.
    """
    view = local_view(x, speed, lane, is_av, agents, p, with_gaps, merged=merged, merge_s=merge_s, adjacent=adjacent)
    A, K = len(view.ego), p.max_neighbours
    nb = np.zeros((A, K, NEIGHBOUR_DIM), np.float32)
    nmask = np.zeros((A, K), bool)
    if A == 0:
        return dataclasses.replace(view, neighbours=nb, neighbour_mask=nmask)
    x = np.asarray(x, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    lane = np.asarray(lane, dtype=np.int64)
    agents = np.asarray(agents, dtype=np.int64)
    rows = np.arange(A)
    xa, va, la = x[agents], speed[agents], lane[agents]
    dx = x[None, :] - xa[:, None]  # [A, V]
    near = np.abs(dx) <= p.neighbour_range_m
    near[rows, agents] = False
    same = lane[None, :] == la[:, None]
    adj_lane = lane[None, :] == _road_keywords(lane, p, merged, merge_s, adjacent)[2][agents][:, None]
    for k, (in_lane, ahead) in enumerate(((same, True), (same, False), (adj_lane, True), (adj_lane, False))):
        cand = near & in_lane & ((dx > 0) if ahead else (dx <= 0))
        key = np.where(cand, np.abs(dx), np.inf)
        j = key.argmin(1)
        found = np.isfinite(key[rows, j])
        gap = np.where(ahead, dx[rows, j] - vehicle_length_m, dx[rows, j] + vehicle_length_m)
        nb[:, k, NB_DX] = np.where(found, gap / p.neighbour_range_m, 0.0)
        nb[:, k, NB_DV] = np.where(found, (speed[j] - va) / p.speed_limit_mps, 0.0)
        nb[:, k, NB_DLANE] = np.where(found, lane[j] - la, 0)
        nb[:, k, NB_AV] = np.where(found, np.asarray(is_av, bool)[j], False)
        nmask[:, k] = found
    return dataclasses.replace(view, neighbours=nb, neighbour_mask=nmask)


#: the general view's fixed scales: the same number means the same on every road
SPEED_SCALE_MPS = GENERAL_SPEED_SCALE_MPS
DISTANCE_SCALE_M = GENERAL_DISTANCE_SCALE_M
LANES_SCALE = 4.0
TIME_SCALE_S = 30.0
#: the general view's ego columns after the first three (speed, distance to the merge point, merged)
GENERAL_EGO = ("stop_distance", "joins", "lanes_left", "lanes_right", "speed_limit", "time_to_merge")


def general_view(
    x, speed, lane, is_av, agents, p: ObservationParams, with_gaps: bool = False, *, stop_s=None, **road
) -> LocalView:
    """:func:`leader_follower_view` in units that mean the same on every road (``env.observation=general``);
    ``road`` holds its keywords (merged, merge_s, adjacent) and the car lanes beside each vehicle's
    lane (lanes_left, lanes_right).

    Speeds are over :data:`SPEED_SCALE_MPS`, distances over :data:`DISTANCE_SCALE_M` (clipped to 1),
    not over the road's speed limit and approach length, and the road's own geometry follows
    (:data:`GENERAL_EGO`): the distance to the line the lane's unmerged vehicles queue at, whether the
    lane joins through a junction (1) or ends (0), the car lanes beside it to the left and to the right
    (over :data:`LANES_SCALE`), the road's speed limit, and the time to the merge point at the current
    speed (over :data:`TIME_SCALE_S`). The reward's ``local_speed`` stays over the road's limit.
    """
    lanes_left, lanes_right = road.pop("lanes_left", None), road.pop("lanes_right", None)
    fixed = dataclasses.replace(p, speed_limit_mps=SPEED_SCALE_MPS, approach_length_m=DISTANCE_SCALE_M)
    view = leader_follower_view(x, speed, lane, is_av, agents, fixed, with_gaps, **road)  # merged, merge_s, adjacent
    agents = np.asarray(agents, dtype=np.int64)
    A = len(agents)
    ego = np.zeros((A, EGO_DIM + len(GENERAL_EGO)), np.float32)
    ego[:, :EGO_DIM] = view.ego
    if A:
        n = len(np.asarray(x))
        xa = np.asarray(x, dtype=np.float64)[agents]
        va = np.asarray(speed, dtype=np.float64)[agents]
        lanes = np.asarray(lane, dtype=np.int64)
        merge_v = _road_keywords(lanes, p, road.get("merged"), road.get("merge_s"), road.get("adjacent"))[1][agents]
        stop_v = merge_v if stop_s is None else np.asarray(stop_s, np.float64)[agents]
        left = np.zeros(n) if lanes_left is None else np.asarray(lanes_left, np.float64)
        right = np.zeros(n) if lanes_right is None else np.asarray(lanes_right, np.float64)
        col = {name: EGO_DIM + i for i, name in enumerate(GENERAL_EGO)}
        ego[:, col["stop_distance"]] = np.minimum(np.maximum(stop_v - xa, 0.0) / DISTANCE_SCALE_M, 1.0)
        ego[:, col["joins"]] = (merge_v - stop_v > 1.0) & ~view.merged
        ego[:, col["lanes_left"]] = np.minimum(left[agents] / LANES_SCALE, 1.0)
        ego[:, col["lanes_right"]] = np.minimum(right[agents] / LANES_SCALE, 1.0)
        ego[:, col["speed_limit"]] = p.speed_limit_mps / SPEED_SCALE_MPS
        ego[:, col["time_to_merge"]] = np.minimum(view.distance_m / np.maximum(va, 1.0) / TIME_SCALE_S, 1.0)
    local_speed = view.local_speed * (SPEED_SCALE_MPS / p.speed_limit_mps)
    return dataclasses.replace(view, ego=ego, local_speed=local_speed)
