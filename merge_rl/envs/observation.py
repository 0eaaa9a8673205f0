"""Local observation and reward of each AV (paper, Sec. II), vectorised with numpy. No SUMO here.

Inputs describe every vehicle in the network at one decision step (length-V arrays):
``x`` front position along the road [m] (merge point at ``approach_length``), ``speed`` [m/s],
``lane`` (0 = ending right lane, 1 = continuing lane; downstream counts as 1), ``is_av``;
``agents`` indexes the controlled AVs (length A).

Observation (normalised):
- ego ``[A, 3]``: speed / v_max, distance to the merge point / approach length (clipped to
  [0, 1]), merged flag (1 once in the continuing lane).
- neighbours ``[A, K, 4]`` for the K nearest vehicles with |dx| <= range: dx / range,
  (v_j - v_i) / v_max, lane_j - lane_i (-1, 0, 1), is_av; padded, with mask ``[A, K]``.

Reward ``R_t = w1 * R_s + w2 * R_c``: ``R_s`` = mean speed / v_max of the ego and every vehicle
within range; ``R_c = -((x - d) / d)^2`` for distance-to-merge ``x <= d`` while not merged, else 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EGO_DIM = 3
NEIGHBOUR_DIM = 4


@dataclass(frozen=True)
class ObservationParams:
    neighbour_range_m: float
    max_neighbours: int
    speed_limit_mps: float
    approach_length_m: float
    merge_threshold_m: float  # d
    w_speed: float
    w_merge: float


@dataclass
class LocalView:
    ego: np.ndarray  # [A, 3] float32
    neighbours: np.ndarray  # [A, K, 4] float32
    neighbour_mask: np.ndarray  # [A, K] bool
    speed_term: np.ndarray  # R_s [A]
    merge_term: np.ndarray  # R_c [A]

    def reward(self, p: ObservationParams) -> np.ndarray:
        return p.w_speed * self.speed_term + p.w_merge * self.merge_term


def merge_term(distance_m: np.ndarray, merged: np.ndarray, d: float) -> np.ndarray:
    """R_c = -((x - d)/d)^2 if x <= d (and not merged), else 0 (paper, Sec. II)."""
    rc = -(((distance_m - d) / d) ** 2)
    return np.where((distance_m <= d) & ~merged, rc, 0.0)


def local_view(x, speed, lane, is_av, agents, p: ObservationParams) -> LocalView:
    x = np.asarray(x, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    lane = np.asarray(lane, dtype=np.int64)
    agents = np.asarray(agents, dtype=np.int64)
    A, K = len(agents), p.max_neighbours
    ego = np.zeros((A, EGO_DIM), np.float32)
    nb = np.zeros((A, K, NEIGHBOUR_DIM), np.float32)
    nmask = np.zeros((A, K), bool)
    if A == 0:
        empty = np.zeros(0)
        return LocalView(ego, nb, nmask, empty, empty)

    xa, va, la = x[agents], speed[agents], lane[agents]
    dist = np.clip(p.approach_length_m - xa, 0.0, None)
    merged = la == 1
    ego[:, 0] = va / p.speed_limit_mps
    ego[:, 1] = np.clip(dist / p.approach_length_m, 0.0, 1.0)
    ego[:, 2] = merged

    dx = x[None, :] - xa[:, None]  # [A, V]
    in_range = np.abs(dx) <= p.neighbour_range_m
    in_range[np.arange(A), agents] = False
    # R_s over the ego and everyone in range
    n_in = in_range.sum(1)
    speed_term = (va + (in_range * speed[None, :]).sum(1)) / (1 + n_in) / p.speed_limit_mps

    # K nearest in range
    key = np.where(in_range, np.abs(dx), np.inf)
    k = min(K, key.shape[1])
    order = np.argsort(key, axis=1, kind="stable")[:, :k]  # [A, k]
    rows = np.arange(A)[:, None]
    valid = np.isfinite(key[rows, order])
    nmask[:, :k] = valid
    nb[:, :k, 0] = np.where(valid, dx[rows, order] / p.neighbour_range_m, 0.0)
    nb[:, :k, 1] = np.where(valid, (speed[order] - va[:, None]) / p.speed_limit_mps, 0.0)
    nb[:, :k, 2] = np.where(valid, lane[order] - la[:, None], 0)
    nb[:, :k, 3] = np.where(valid, np.asarray(is_av, bool)[order], False)

    return LocalView(ego, nb, nmask, speed_term, merge_term(dist, merged, p.merge_threshold_m))


def target_lane_gaps(x, speed, lane, agents, vehicle_length_m: float = 5.0, cap_s: float = 10.0) -> np.ndarray:
    """Time headways [s] to the lead and lag vehicle in the continuing lane, ``[A, 2]``.

    Lead: (x_lead - length - x_ego) / v_ego; lag: (x_ego - length - x_lag) / v_lag; speeds
    floored at 0.1 m/s, overlaps give 0, a missing vehicle or a headway over ``cap_s`` gives
    ``cap_s``. Used by the gap-acceptance rule, not by the learned policy.
    """
    x = np.asarray(x, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    agents = np.asarray(agents, dtype=np.int64)
    out = np.full((len(agents), 2), cap_s, np.float32)
    if len(agents) == 0:
        return out
    target = np.asarray(lane) == 1
    dx = x[None, :] - x[agents][:, None]  # [A, V]
    target_row = np.broadcast_to(target, dx.shape).copy()
    target_row[np.arange(len(agents)), agents] = False
    ahead = np.where(target_row & (dx > 0), dx, np.inf)
    behind = np.where(target_row & (dx <= 0), -dx, np.inf)
    j_lead, j_lag = ahead.argmin(1), behind.argmin(1)
    has_lead = np.isfinite(ahead.min(1))
    has_lag = np.isfinite(behind.min(1))
    rows = np.arange(len(agents))
    lead_s = np.clip(ahead[rows, j_lead] - vehicle_length_m, 0, None) / np.maximum(speed[agents], 0.1)
    lag_s = np.clip(behind[rows, j_lag] - vehicle_length_m, 0, None) / np.maximum(speed[j_lag], 0.1)
    out[:, 0] = np.where(has_lead, np.minimum(lead_s, cap_s), cap_s)
    out[:, 1] = np.where(has_lag, np.minimum(lag_s, cap_s), cap_s)
    return out
