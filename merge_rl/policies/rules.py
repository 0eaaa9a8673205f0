"""Rule policies as TensorDict modules that act through the same env as the learned policy.

Each writes ``("agents","action")`` [*B, N] (0 keep lane, 1 request a merge left) from the env's
TensorDict, so every baseline is scored by the same env and metrics code. ``lc2013`` is not a
module-level rule: it hands the AVs back to SUMO's own lane-change model through the env option
``env.control=lc2013`` (see :data:`RULE_ENV_OVERRIDES`); its module only fills the action key.
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

MASK = ("agents", "mask")
GAPS = ("agents", "target_gaps")
ACTION = ("agents", "action")


class KeepLane(nn.Module):
    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return torch.zeros(mask.shape, dtype=torch.long)


class AlwaysMerge(nn.Module):
    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return torch.ones(mask.shape, dtype=torch.long)


class RandomLane(nn.Module):
    """Request a merge with probability ``p`` at every decision."""

    def __init__(self, p: float = 0.5, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.p, self.generator = p, generator

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return (torch.rand(mask.shape, generator=self.generator) < self.p).long()


class GapAcceptance(nn.Module):
    """Merge when both the lead and the lag time headway in the target lane exceed ``headway_s``."""

    def __init__(self, headway_s: float = 1.0) -> None:
        super().__init__()
        self.headway_s = headway_s

    def forward(self, gaps: torch.Tensor) -> torch.Tensor:
        return (gaps > self.headway_s).all(-1).long()


RULES = ("keep_lane", "always_merge", "gap_acceptance", "random", "lc2013")
RULE_ENV_OVERRIDES: dict[str, list[str]] = {"lc2013": ["env.control=lc2013"]}


def make_rule_policy(name: str, *, headway_s: float = 1.0, p: float = 0.5, seed: int = 0) -> TensorDictModule:
    """The rule ``name`` (one of :data:`RULES`) as a TensorDictModule writing ``("agents","action")``."""
    if name == "gap_acceptance":
        return TensorDictModule(GapAcceptance(headway_s), in_keys=[GAPS], out_keys=[ACTION])
    modules = {
        "keep_lane": KeepLane,
        "lc2013": KeepLane,  # actions are ignored under env.control=lc2013
        "always_merge": AlwaysMerge,
        "random": lambda: RandomLane(p, torch.Generator().manual_seed(seed)),
    }
    if name not in modules:
        raise ValueError(f"policy must be one of {list(RULES)}, got {name!r}")
    return TensorDictModule(modules[name](), in_keys=[MASK], out_keys=[ACTION])
