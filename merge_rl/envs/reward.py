"""The per-agent reward as named terms, each weighted from :class:`~merge_rl.config.RewardConfig`.

    R_i = w_speed * R_s + w_merge * R_c - collision_penalty * C

* ``speed`` ``R_s`` (paper, Sec. II): mean speed / v_max of the ego and every vehicle within the
  observation range (:attr:`~merge_rl.envs.observation.LocalView.local_speed`);
* ``merge`` ``R_c`` (paper, Sec. II): ``-((x - d) / d)^2`` for a distance to the merge point
  ``x <= d`` while not merged, else 0;
* ``collision`` ``C``: 1 for an AV in a collision during the step (not in the paper).

Adding a term: a function computing it per agent here, its name in :data:`TERMS` with its weight
in :func:`weights`, the weight's field in ``RewardConfig``. The env logs every weighted term per
step (``metrics`` ``reward_<term>``, summed over the agents that acted). No SUMO here.
"""
from __future__ import annotations

import numpy as np

TERMS = ("speed", "merge", "collision")


def merge_term(distance_m: np.ndarray, merged: np.ndarray, d: float) -> np.ndarray:
    """R_c = -((x - d)/d)^2 if x <= d (and not merged), else 0 (paper, Sec. II)."""
    u = (np.asarray(distance_m, dtype=np.float64) - d) / d
    return np.where((np.asarray(distance_m) <= d) & ~np.asarray(merged, bool), -(u * u), 0.0)


def weights(cfg) -> dict[str, float]:
    """Weight of each of :data:`TERMS` from a ``RewardConfig`` (the collision penalty counts negative)."""
    return {"speed": cfg.w_speed, "merge": cfg.w_merge, "collision": -cfg.collision_penalty}


def agent_terms(view, collided: np.ndarray, cfg) -> dict[str, np.ndarray]:
    """Unweighted terms ``[A]`` of the agents of ``view`` (a ``LocalView``); ``collided`` ``[A]`` bool."""
    return {
        "speed": view.local_speed,
        "merge": merge_term(view.distance_m, view.merged, cfg.merge_threshold_m),
        "collision": np.asarray(collided, dtype=np.float64),
    }


def weighted_terms(terms: dict[str, np.ndarray], cfg) -> dict[str, np.ndarray]:
    """Each term times its weight."""
    w = weights(cfg)
    return {name: w[name] * terms[name] for name in TERMS}


def total(terms: dict[str, np.ndarray], cfg) -> np.ndarray:
    """``R_i``: the sum of the weighted terms."""
    return sum(weighted_terms(terms, cfg).values())
