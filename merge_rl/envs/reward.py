"""The per-agent reward as named terms, each weighted from :class:`~merge_rl.config.RewardConfig`.

    R_i = w_speed * R_s + w_merge * R_c - collision_penalty * C                  (per agent)
          - w_delay * D + w_discharge * Q - emergency_brake_penalty * B            (team, shared)

* ``speed`` ``R_s`` (paper, Sec. II): mean speed / v_max of the ego and every vehicle within the
  observation range (:attr:`~merge_rl.envs.observation.LocalView.local_speed`);
* ``merge`` ``R_c`` (paper, Sec. II): ``-((x - d) / d)^2`` for a distance to the merge point
  ``x <= d`` while not merged, else 0;
* ``collision`` ``C``: 1 for an AV in a collision during the step (not in the paper);
* ``delay`` ``D`` (team): delay accrued during the step by every due vehicle, HDVs and vehicles
  waiting to be inserted included (:mod:`merge_rl.envs.delay`), per second of the step, i.e. the
  number of vehicles being delayed; waiting vehicles count, so holding the inflow back cannot pay;
* ``discharge`` ``Q`` (team): vehicles that reached the end of the road during the step;
* ``emergency_brake`` ``B`` (team): SUMO's emergency brakes (any vehicle) during the step.

The team terms are 0 unless weighted (``scenario=cooperative`` weights them and zeroes R_s, R_c).

Adding a term: a function computing it per agent here, its name in :data:`TERMS` with its weight
in :func:`weights`, the weight's field in ``RewardConfig``. The env logs every weighted term per
step (``metrics`` ``reward_<term>``, summed over the agents that acted). No SUMO here.
"""
from __future__ import annotations

import numpy as np

AGENT_TERMS = ("speed", "merge", "collision")
TEAM_TERMS = ("delay", "discharge", "emergency_brake")
TERMS = AGENT_TERMS + TEAM_TERMS


def merge_term(distance_m: np.ndarray, merged: np.ndarray, d: float) -> np.ndarray:
    """R_c = -((x - d)/d)^2 if x <= d (and not merged), else 0 (paper, Sec. II)."""
    u = (np.asarray(distance_m, dtype=np.float64) - d) / d
    return np.where((np.asarray(distance_m) <= d) & ~np.asarray(merged, bool), -(u * u), 0.0)


def weights(cfg) -> dict[str, float]:
    """Weight of each of :data:`TERMS` from a ``RewardConfig`` (the collision penalty counts negative)."""
    return {"speed": cfg.w_speed, "merge": cfg.w_merge, "collision": -cfg.collision_penalty,
            "delay": -cfg.w_delay, "discharge": cfg.w_discharge, "emergency_brake": -cfg.emergency_brake_penalty}


def team_terms(delay_s: float, interval_s: float, discharged: int, emergency_brakes: float) -> dict[str, float]:
    """Unweighted team terms of one step (the same for every agent)."""
    return {"delay": delay_s / interval_s, "discharge": float(discharged), "emergency_brake": float(emergency_brakes)}


def agent_terms(view, collided: np.ndarray, cfg) -> dict[str, np.ndarray]:
    """Unweighted per-agent terms ``[A]`` of the agents of ``view`` (a ``LocalView``); ``collided`` ``[A]`` bool."""
    return {
        "speed": view.local_speed,
        "merge": merge_term(view.distance_m, view.merged, cfg.merge_threshold_m),
        "collision": np.asarray(collided, dtype=np.float64),
    }


def weighted_terms(terms: dict[str, np.ndarray], cfg) -> dict[str, np.ndarray]:
    """Each term of ``terms`` (agent terms, team terms or both) times its weight."""
    w = weights(cfg)
    return {name: w[name] * value for name, value in terms.items()}


def total(terms: dict[str, np.ndarray], cfg) -> np.ndarray:
    """``R_i``: the sum of the weighted terms."""
    return sum(weighted_terms(terms, cfg).values())
