"""The reward as registered terms, each one function of a step's context with a scope and a weight.

    R_i = w_speed * R_s + w_merge * R_c - collision_penalty * C                  (agent terms)
          - w_delay * D + w_discharge * Q - emergency_brake_penalty * B            (team terms, shared)
          + sum of the registered terms' weight * value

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

Adding a term is one function and one :func:`register_term` call: ``fn(ctx: StepContext)``
returns the term per agent (``[A]``, scope ``"agent"``) or one number for everyone (scope
``"team"``); its weight is ``env.reward.weights.<name>`` (0 when absent) unless the term reads it
from a field of its own. The env logs every weighted term per step (``metrics`` ``reward_<term>``,
summed over the agents that acted). No SUMO here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

AGENT, TEAM = "agent", "team"


@dataclass(frozen=True)
class StepContext:
    """What a reward term may read of one decision step (rows: the agents that acted)."""

    view: object  # their LocalView (merge_rl.envs.observation): local speed, distance to the merge point, merged
    collided: np.ndarray  # [A] bool: in a collision during the step
    delay_s: float  # delay accrued by every due vehicle during the step (merge_rl.envs.delay)
    interval_s: float  # the decision interval
    discharged: int  # vehicles that reached the end of the road
    emergency_brakes: float  # SUMO's emergency brakes, any vehicle
    config: object  # the RewardConfig


@dataclass(frozen=True)
class Term:
    name: str
    scope: str  # AGENT or TEAM
    fn: Callable[[StepContext], object]
    weight: Callable[[object], float]  # RewardConfig -> the term's weight (the sign included)


REGISTERED: dict[str, Term] = {}


def register_term(
    name: str, fn: Callable[[StepContext], object], *, scope: str, weight: Callable[[object], float] | None = None
) -> Term:
    """Register the reward term ``name``; ``weight`` defaults to ``env.reward.weights.<name>`` (0 if absent)."""
    if scope not in (AGENT, TEAM):
        raise ValueError(f"scope must be {AGENT!r} or {TEAM!r}, got {scope!r}")
    w = weight or (lambda cfg: float(cfg.weights.get(name, 0.0)))
    term = REGISTERED[name] = Term(name, scope, fn, w)
    return term


def merge_term(distance_m: np.ndarray, merged: np.ndarray, d: float) -> np.ndarray:
    """R_c = -((x - d)/d)^2 if x <= d (and not merged), else 0 (paper, Sec. II)."""
    u = (np.asarray(distance_m, dtype=np.float64) - d) / d
    return np.where((np.asarray(distance_m) <= d) & ~np.asarray(merged, bool), -(u * u), 0.0)


register_term("speed", lambda ctx: ctx.view.local_speed, scope=AGENT, weight=lambda cfg: cfg.w_speed)
register_term(
    "merge",
    lambda ctx: merge_term(ctx.view.distance_m, ctx.view.merged, ctx.config.merge_threshold_m),
    scope=AGENT,
    weight=lambda cfg: cfg.w_merge,
)
register_term(
    "collision",
    lambda ctx: np.asarray(ctx.collided, dtype=np.float64),
    scope=AGENT,
    weight=lambda cfg: -cfg.collision_penalty,
)
register_term("delay", lambda ctx: ctx.delay_s / ctx.interval_s, scope=TEAM, weight=lambda cfg: -cfg.w_delay)
register_term("discharge", lambda ctx: float(ctx.discharged), scope=TEAM, weight=lambda cfg: cfg.w_discharge)
register_term(
    "emergency_brake",
    lambda ctx: float(ctx.emergency_brakes),
    scope=TEAM,
    weight=lambda cfg: -cfg.emergency_brake_penalty,
)

AGENT_TERMS = ("speed", "merge", "collision")  # the built-in terms, in the order they are summed
TEAM_TERMS = ("delay", "discharge", "emergency_brake")
TERMS = AGENT_TERMS + TEAM_TERMS


def term_names() -> tuple[str, ...]:
    """Every registered term, in the order the reward sums them: the built-ins, then the others."""
    return TERMS + tuple(n for n in REGISTERED if n not in TERMS)


def weights(cfg) -> dict[str, float]:
    """Weight of every registered term from a ``RewardConfig`` (the penalties count negative)."""
    return {name: REGISTERED[name].weight(cfg) for name in term_names()}


def _ctx(view=None, collided=None, cfg=None, delay_s=0.0, interval_s=1.0, discharged=0, emergency_brakes=0.0):
    return StepContext(view, collided, delay_s, interval_s, discharged, emergency_brakes, cfg)


def team_terms(
    delay_s: float, interval_s: float, discharged: int, emergency_brakes: float, cfg=None
) -> dict[str, float]:
    """Unweighted team terms of one step (the same for every agent)."""
    ctx = _ctx(
        cfg=cfg, delay_s=delay_s, interval_s=interval_s, discharged=discharged, emergency_brakes=emergency_brakes
    )
    return {n: REGISTERED[n].fn(ctx) for n in term_names() if REGISTERED[n].scope == TEAM}


def agent_terms(view, collided: np.ndarray, cfg) -> dict[str, np.ndarray]:
    """Unweighted per-agent terms ``[A]`` of the agents of ``view`` (a ``LocalView``); ``collided`` ``[A]`` bool."""
    ctx = _ctx(view, collided, cfg)
    return {n: np.asarray(REGISTERED[n].fn(ctx)) for n in term_names() if REGISTERED[n].scope == AGENT}


def step_terms(ctx: StepContext) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``(agent terms {name: [A]}, team terms {name: float})`` of one step, unweighted."""
    agent = {n: np.asarray(REGISTERED[n].fn(ctx)) for n in term_names() if REGISTERED[n].scope == AGENT}
    team = {n: REGISTERED[n].fn(ctx) for n in term_names() if REGISTERED[n].scope == TEAM}
    return agent, team


def weighted_terms(terms: dict[str, np.ndarray], cfg) -> dict[str, np.ndarray]:
    """Each term of ``terms`` (agent terms, team terms or both) times its weight."""
    w = weights(cfg)
    return {name: w[name] * value for name, value in terms.items()}


def total(terms: dict[str, np.ndarray], cfg) -> np.ndarray:
    """``R_i``: the sum of the weighted terms."""
    return sum(weighted_terms(terms, cfg).values())
