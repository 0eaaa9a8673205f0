"""Decentralised actor: each agent's own observation -> 2 logits (keep lane / merge), masked to the legal actions.

Weights are shared by all agents (slots). The policy is the MA-POCA actor pi(a_i | o_i)
(Cohen et al. 2021, Sec. 4): ego features and attention over the agent's neighbours.
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from merge_rl.models.attention import ObservationEncoder, per_active

#: Input keys of the actor, in the order ``PolicyNet.forward`` takes them.
ACTOR_IN_KEYS = [
    ("agents", "ego"),
    ("agents", "neighbours"),
    ("agents", "neighbour_mask"),
    ("agents", "mask"),
]
#: Legal actions ``[*B, N, n_actions]`` (bool), read by the action distribution.
ACTION_MASK_KEY = ("agents", "action_mask")


class PolicyNet(nn.Module):
    """Per-agent logits.

    ``forward(ego [*B, N, E], neighbours [*B, N, K, F], neighbour_mask [*B, N, K],
    mask [*B, N])`` -> logits ``[*B, N, n_actions]`` (zeros in inactive slots).
    """

    def __init__(
        self, ego_dim: int = 3, neighbour_dim: int = 4, hidden: int = 128, heads: int = 4,
        n_actions: int = 2,
    ) -> None:
        super().__init__()
        self.encoder = ObservationEncoder(ego_dim, neighbour_dim, hidden, heads)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        return per_active(lambda e, n, m: self.head(self.encoder.rows(e, n, m)), mask, ego, neighbours, neighbour_mask)


def make_actor(
    ego_dim: int = 3, neighbour_dim: int = 4, hidden: int = 128, heads: int = 4,
    n_actions: int = 2, spec=None,
) -> ProbabilisticActor:
    """Build the stochastic policy as a TorchRL ``ProbabilisticActor``.

    Reads :data:`ACTOR_IN_KEYS` and :data:`ACTION_MASK_KEY`, writes ``("agents","logits")``
    ``[*B, N, n_actions]``, ``("agents","action")`` int64 ``[*B, N]`` (an index, TorchRL's
    ``MaskedCategorical``: an illegal action has probability 0, so a decision with one legal
    action has log-probability 0 and entropy 0) and ``("agents","action_log_prob")`` ``[*B, N]``. Samples by default (``RANDOM``);
    under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` it takes the argmax
    (the categorical's mode). ``spec``: optional action spec, passed to the actor.
    """
    module = TensorDictModule(
        PolicyNet(ego_dim, neighbour_dim, hidden, heads, n_actions),
        in_keys=list(ACTOR_IN_KEYS),
        out_keys=[("agents", "logits")],
    )
    return ProbabilisticActor(
        module,
        in_keys={"logits": ("agents", "logits"), "mask": ACTION_MASK_KEY},
        out_keys=[("agents", "action")],
        spec=spec,
        distribution_class=MaskedCategorical,
        return_log_prob=True,
        log_prob_key=("agents", "action_log_prob"),
        default_interaction_type=ExplorationType.RANDOM,
    )
