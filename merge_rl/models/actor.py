"""Decentralised actor: each agent's own observation -> 2 logits (keep lane / merge), masked to the legal actions.

Weights are shared by all agents (slots). The policy is the MA-POCA actor pi(a_i | o_i)
(Cohen et al. 2021, Sec. 4): ego features and attention over the agent's neighbours.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from merge_rl.models.attention import ObservationEncoder, per_active, run_layers

#: Input keys of the actor, in the order ``PolicyNet.forward`` takes them.
ACTOR_IN_KEYS = [
    ("agents", "ego"),
    ("agents", "neighbours"),
    ("agents", "neighbour_mask"),
    ("agents", "mask"),
]
#: Legal actions ``[*B, N, n_actions]`` (bool), read by the action distribution.
ACTION_MASK_KEY = ("agents", "action_mask")
#: The sampled action index ``[*B, N]`` (int64) and its log-probability ``[*B, N]``.
ACTION_KEY = ("agents", "action")
LOG_PROB_KEY = ("agents", "action_log_prob")


class PolicyNet(nn.Module):
    """Per-agent logits.

    ``forward(ego [*B, N, E], neighbours [*B, N, K, F], neighbour_mask [*B, N, K],
    mask [*B, N])`` -> logits ``[*B, N, n_actions]`` (zeros in inactive slots).
    """

    def __init__(
        self,
        ego_dim: int = 3,
        neighbour_dim: int = 4,
        hidden: int = 128,
        heads: int = 4,
        n_actions: int = 2,
        initial_logits: list[float] | None = None,
        neighbour_hidden: int | None = None,
    ) -> None:
        super().__init__()
        self.encoder = ObservationEncoder(ego_dim, neighbour_dim, hidden, heads, neighbour_hidden)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))
        if initial_logits is not None:  # start near a prior policy: small output weights, the prior as bias
            with torch.no_grad():
                self.head[-1].weight.mul_(0.01)
                self.head[-1].bias.copy_(torch.as_tensor(initial_logits, dtype=self.head[-1].bias.dtype))

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        return per_active(
            lambda e, n, m: run_layers(self.head, self.encoder.rows(e, n, m)), mask, ego, neighbours, neighbour_mask
        )

    def rollout_logits(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        """:meth:`forward`'s logits (to float rounding) in fewer operations, for one rollout step's
        few agents: every active agent attends (one that sees no neighbour pools to zeros, as in
        :meth:`ObservationEncoder.rows`) and the neighbour sets are not packed. Both save work
        only over thousands of rows with gradients, where :meth:`forward` runs (the loss)."""
        return per_active(
            lambda e, n, m: run_layers(self.head, self.encoder(e, n, m, pack=False)),
            mask,
            ego,
            neighbours,
            neighbour_mask,
        )


def make_actor(
    ego_dim: int = 3,
    neighbour_dim: int = 4,
    hidden: int = 128,
    heads: int = 4,
    n_actions: int = 2,
    spec=None,
    initial_logits: list[float] | None = None,
    neighbour_hidden: int | None = None,
) -> ProbabilisticActor:
    """Build the stochastic policy as a TorchRL ``ProbabilisticActor``.

    Reads :data:`ACTOR_IN_KEYS` and :data:`ACTION_MASK_KEY`, writes ``("agents","logits")``
    ``[*B, N, n_actions]``, ``("agents","action")`` int64 ``[*B, N]`` (an index, TorchRL's
    ``MaskedCategorical``: an illegal action has probability 0, so a decision with one legal
    action has log-probability 0 and entropy 0) and ``("agents","action_log_prob")`` ``[*B, N]``. Samples by default (``RANDOM``);
    under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` it takes the argmax
    (the categorical's mode). ``spec``: optional action spec, passed to the actor.
    ``neighbour_hidden``: width of the neighbour attention (:class:`ObservationEncoder`).
    """
    module = TensorDictModule(
        PolicyNet(ego_dim, neighbour_dim, hidden, heads, n_actions, initial_logits, neighbour_hidden),
        in_keys=list(ACTOR_IN_KEYS),
        out_keys=[("agents", "logits")],
    )
    return ProbabilisticActor(
        module,
        in_keys={"logits": ("agents", "logits"), "mask": ACTION_MASK_KEY},
        out_keys=[ACTION_KEY],
        spec=spec,
        distribution_class=MaskedCategorical,
        return_log_prob=True,
        log_prob_key=LOG_PROB_KEY,
        default_interaction_type=ExplorationType.RANDOM,
    )


class SamplingPolicy(TensorDictModuleBase):
    """:func:`make_actor`'s policy for rollouts: its ``PolicyNet`` (the same parameters, not a copy)
    and the same masked categorical draw, in a few plain torch operations.

    Why: at a handful of agents per step the TensorDict wrappers and the distribution object of
    the ``ProbabilisticActor`` cost as much as the net itself (``benchmarks/policy_latency.py``).
    The draw is TorchRL's ``MaskedCategorical`` operation for operation (illegal logits at -inf,
    normalised, ``torch.multinomial`` on the softmax, the log-probability as a cross-entropy), so
    a run samples the same actions from the same random stream, except that a step where no agent
    has a choice (an empty road, no AV near the merge: two thirds of the default scenario's steps)
    skips the net and the draw and takes the only legal action with log-probability 0. Writes :data:`ACTION_KEY` and
    :data:`LOG_PROB_KEY` (the loss recomputes the logits); under
    ``set_exploration_type(DETERMINISTIC | MODE)`` the argmax, with log-probability.
    """

    def __init__(self, net: PolicyNet) -> None:
        super().__init__()
        self.net = net
        self.in_keys = [*ACTOR_IN_KEYS, ACTION_MASK_KEY]
        self.out_keys = [ACTION_KEY, LOG_PROB_KEY]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        agents = tensordict.get("agents")
        legal = agents.get(ACTION_MASK_KEY[1])
        if not (legal.sum(-1) > 1).any():  # nobody has a choice: the only legal action, for sure
            action = legal.long().argmax(-1)
            agents.set(ACTION_KEY[1], action)
            agents.set(LOG_PROB_KEY[1], torch.zeros(action.shape))
            return tensordict
        logits = self.net.rollout_logits(*(agents.get(key[1]) for key in ACTOR_IN_KEYS))
        logits = logits.masked_fill(~legal, float("-inf"))
        logits = logits - logits.logsumexp(-1, keepdim=True)
        probs = logits.softmax(-1)
        if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE):
            action = probs.argmax(-1)
        else:
            action = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, True).T.reshape(probs.shape[:-1])
        by_class = logits.permute(0, -1, *range(1, logits.ndim - 1)) if logits.ndim > 2 else logits
        log_prob = -nn.functional.cross_entropy(by_class, action, reduction="none")
        agents.set(ACTION_KEY[1], action)
        agents.set(LOG_PROB_KEY[1], torch.where(log_prob.isfinite(), log_prob, float("-inf")))
        return tensordict


def rollout_policy(policy: TensorDictModuleBase) -> TensorDictModuleBase:
    """The :class:`SamplingPolicy` of an actor built by :func:`make_actor`; any other policy (an
    algorithm registered with its own actor) as it is."""
    if (
        isinstance(policy, ProbabilisticActor)
        and isinstance(policy.module[0], TensorDictModule)
        and isinstance(policy.module[0].module, PolicyNet)
        and policy.module[1].distribution_class is MaskedCategorical
    ):
        return SamplingPolicy(policy.module[0].module)
    return policy
