"""Rule policies as TensorDict modules that act through the same env as the learned policy.

Each writes ``("agents","action")`` [*B, N] (an index of :mod:`merge_rl.actions`' sets: keep lane,
request a merge toward the lane that continues; with ``env.actions=cooperative`` also keep and ease
off, change lane and ease off, where the change is a move over on a continuing lane) from the env's
TensorDict, so every baseline is scored by the same env and metrics code on any road. A rule of
both sets decides with the merge set's actions, which open the cooperative set in the same order.
The merging rules act only on AVs that still have to merge (the ego's merged flag is 0). ``lc2013``
is not a module-level rule: it hands the AVs back to SUMO's own lane-change model through the env
option ``env.control=lc2013`` (its registered ``env_overrides``); its module only fills the action key.
Each rule is registered here (:mod:`merge_rl.policies.registry`), in the evaluation's table order.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.actions import ACTION_SETS, IDLE
from merge_rl.observation_registry import (  # noqa: F401 - ADJACENT_LEADER: re-exported for the oracle
    ADJACENT_LEADER,
    EGO_DISTANCE,
    EGO_MERGED,
    NB_DLANE,
    NB_DX,
)
from merge_rl.policies.registry import RULES, register  # noqa: F401 - RULES: re-exported for the config

MASK = ("agents", "mask")
GAPS = ("agents", "target_gaps")
EGO = ("agents", "ego")
NEIGHBOURS = ("agents", "neighbours")
NEIGHBOUR_MASK = ("agents", "neighbour_mask")
ACTION = ("agents", "action")
ACTION_MASK = ("agents", "action_mask")
#: ``table[change, ease_off]`` -> the action index: of the sets every rule acts in, and of the cooperative set
BOTH_SETS = ACTION_SETS["merge"].table
COOPERATIVE = ACTION_SETS["cooperative"].table
MOVE_OVER = ACTION_SETS["cooperative"].index("merge")  # the lane change: a move over on a continuing lane


def act(table, change: torch.Tensor, ease_off: torch.Tensor | None = None) -> torch.Tensor:
    """The action index (int64) of the lane intent ``change`` and the longitudinal intent ``ease_off``
    (bool tensors; none: cruise) in an action set's ``table``."""
    if ease_off is None:
        ease_off = torch.zeros_like(change)
    return torch.from_numpy(table)[change.long(), ease_off.long()]


class KeepLane(nn.Module):
    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return torch.full(mask.shape, IDLE, dtype=torch.long)


def _unmerged(ego: torch.Tensor) -> torch.Tensor:
    return ego[..., EGO_MERGED] < 0.5


class AlwaysMerge(nn.Module):
    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        return act(BOTH_SETS, _unmerged(ego))


class RandomLane(nn.Module):
    """Request a merge with probability ``p`` at every decision."""

    def __init__(self, p: float = 0.5, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.p, self.generator = p, generator

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return act(BOTH_SETS, torch.rand(mask.shape, generator=self.generator) < self.p)


class GapAcceptance(nn.Module):
    """Merge when both the lead and the lag time headway in the target lane exceed ``headway_s``."""

    def __init__(self, headway_s: float = 1.0) -> None:
        super().__init__()
        self.headway_s = headway_s

    def forward(self, gaps: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        return act(BOTH_SETS, (gaps > self.headway_s).all(-1) & _unmerged(ego))


class Zipper(nn.Module):
    """Request the merge only within ``zipper_m`` of the merge point (a late, zipper-style merge)."""

    def __init__(self, zipper_m: float = 100.0, approach_length_m: float = 300.0) -> None:
        super().__init__()
        self.threshold = zipper_m / approach_length_m  # the ego's distance feature is distance / approach length

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        return act(BOTH_SETS, (ego[..., EGO_DISTANCE] <= self.threshold) & _unmerged(ego))


class Courtesy(nn.Module):
    """Cooperative rule (``env.actions=cooperative``): AVs that must merge request the merge at once;
    a merged AV within ``distance_m`` of the merge point, while a vehicle is ahead of it in the
    adjacent lane (the side mergers come from) within ``gap_m`` (bumper gap), eases off to open a
    gap, and moves over as well where the road lets it (the move over is legal)."""

    def __init__(
        self,
        gap_m: float = 10.0,
        distance_m: float = 150.0,
        approach_length_m: float = 300.0,
        neighbour_range_m: float = 100.0,
    ) -> None:
        super().__init__()
        self.gap = gap_m / neighbour_range_m  # the neighbour's dx feature is the gap / range
        self.distance = distance_m / approach_length_m

    def forward(
        self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor, action_mask: torch.Tensor
    ) -> torch.Tensor:
        merged = ego[..., EGO_MERGED] > 0.5
        lead = neighbours[..., ADJACENT_LEADER, :]
        alongside = neighbour_mask[..., ADJACENT_LEADER] & (lead[..., NB_DX] >= 0) & (lead[..., NB_DX] <= self.gap)
        yield_ = merged & alongside & (lead[..., NB_DLANE] != 0) & (ego[..., EGO_DISTANCE] <= self.distance)
        move_over = yield_ & action_mask[..., MOVE_OVER]  # where the move over is legal
        # unmerged: merge; merged: ease off while yielding, moving over as well where it may
        return act(COOPERATIVE, ~merged | move_over, yield_)


def _module(net: nn.Module, *in_keys) -> TensorDictModule:
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[ACTION])


def _approach(env) -> float:
    if env is None:
        raise ValueError("this rule reads the road's geometry: pass env= (the env config)")
    return env.road_model.approach_length_m


def _params(params, name: str):
    if params is None:
        raise ValueError(f"the rule {name!r} has parameters: pass params= (a RuleConfig, the evaluation's rules.*)")
    return params


register(
    "lc2013",
    lambda params, env, seed: _module(KeepLane(), MASK),  # actions are ignored under lc2013
    env_overrides=("env.control=lc2013",),
)
register("always_merge", lambda params, env, seed: _module(AlwaysMerge(), EGO))
register("zipper", lambda params, env, seed: _module(Zipper(_params(params, "zipper").zipper_m, _approach(env)), EGO))
register(
    "gap_acceptance",
    lambda params, env, seed: _module(GapAcceptance(_params(params, "gap_acceptance").gap_headway_s), GAPS, EGO),
)
register(
    "courtesy",
    lambda params, env, seed: _module(
        Courtesy(
            _params(params, "courtesy").courtesy_gap_m,
            params.courtesy_distance_m,
            _approach(env),
            env.neighbour_range_m,
        ),
        EGO,
        NEIGHBOURS,
        NEIGHBOUR_MASK,
        ACTION_MASK,
    ),
    action_sets=("cooperative",),
)  # it eases off
register("keep_lane", lambda params, env, seed: _module(KeepLane(), MASK))
register("random", lambda params, env, seed: _module(RandomLane(0.5, torch.Generator().manual_seed(seed)), MASK))
