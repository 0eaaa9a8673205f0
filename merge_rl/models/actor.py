"""Decentralised actor: each agent's own observation -> 2 logits (keep lane / merge), masked to the legal actions.

Weights are shared by all agents (slots). The policy is the MA-POCA actor pi(a_i | o_i)
(Cohen et al. 2021, Sec. 4): ego features and attention over the agent's neighbours.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from merge_rl.models.attention import ObservationEncoder, per_active, run_layers
from merge_rl.models.rollout_net import NumpyPolicyNet
from merge_rl.models.sizes import DEFAULT_SIZES, ModelSizes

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
        self, sizes: ModelSizes = DEFAULT_SIZES, initial_logits: list[float] | None = None, output_scale: float = 0.01
    ) -> None:
        super().__init__()
        hidden = sizes.hidden
        self.encoder = ObservationEncoder.of(sizes)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, sizes.n_actions))
        if initial_logits is not None:  # start near a prior policy: small output weights, the prior as bias
            with torch.no_grad():
                self.head[-1].weight.mul_(output_scale)
                self.head[-1].bias.copy_(torch.as_tensor(initial_logits, dtype=self.head[-1].bias.dtype))

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        return per_active(
            lambda e, n, m: run_layers(self.head, self.encoder.rows(e, n, m)), mask, ego, neighbours, neighbour_mask
        )

    def decide(self, ego, neighbours, neighbour_mask) -> torch.Tensor:
        """Logits ``[M, n_actions]`` of ``M`` agents' rows (``ego [M, E]``, ``neighbours [M, K, F]``,
        ``neighbour_mask [M, K]``): :meth:`forward`'s logits (to float rounding) as a rollout step
        computes them: every row attends (one that sees no neighbour pools to zeros, as in
        :meth:`ObservationEncoder.rows`) and the neighbour sets are not packed (both save work only
        over thousands of rows with gradients, where :meth:`forward` runs: the loss). The torch
        statement of what the collectors' numpy twin
        (:class:`merge_rl.models.rollout_net.NumpyPolicyNet`) computes, and its reference in the tests."""
        return run_layers(self.head, self.encoder(ego, neighbours, neighbour_mask, pack=False))

    def rollout_logits(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        """:meth:`decide` on the active slots of ``[*B, N, ...]`` inputs, zeros elsewhere (as :meth:`forward`)."""
        return per_active(self.decide, mask, ego, neighbours, neighbour_mask)


def make_actor(
    sizes: ModelSizes = DEFAULT_SIZES,
    spec=None,
    initial_logits: list[float] | None = None,
    output_scale: float = 0.01,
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
        PolicyNet(sizes, initial_logits, output_scale),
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
    and the same masked categorical draw, in numpy.

    Why: at a handful of agents per step the TensorDict wrappers and the distribution object of
    the ``ProbabilisticActor`` cost as much as the net itself, and the net's forty-odd torch
    operations cost their dispatch, not their arithmetic (``benchmarks/policy_latency.py``). The
    draw is TorchRL's ``MaskedCategorical`` sample: ``torch.multinomial`` of one sample per slot,
    which torch computes as ``argmax(p / q)`` with ``q ~ Exp(1)`` drawn for every slot and action;
    here ``q`` is drawn the same way (the same numbers from torch's random stream), and the net
    (:class:`merge_rl.models.rollout_net.NumpyPolicyNet`, views of the same parameters), the
    softmax and the log-probability run only on the slots with a choice (two or more legal
    actions). Every other slot takes its only legal action with log-probability 0, which is what
    the draw gives it, and a step where no slot has a choice (an empty road, no AV near the merge:
    most of the default scenario's steps) draws nothing. So a run samples the same actions, with
    the same log-probabilities (to float rounding), from the same random stream
    (``tests/models/test_sampling_policy.py``). Writes :data:`ACTION_KEY` and :data:`LOG_PROB_KEY`
    (the loss recomputes the logits); under ``set_exploration_type(DETERMINISTIC | MODE)`` the
    argmax, with log-probability.
    """

    def __init__(self, net: PolicyNet) -> None:
        super().__init__()
        self.net = net
        self.in_keys = [*ACTOR_IN_KEYS, ACTION_MASK_KEY]
        self.out_keys = [ACTION_KEY, LOG_PROB_KEY]
        self.__dict__["_numpy"] = None  # the numpy twin: views of this process's parameters, not pickled

    def __getstate__(self):
        return {**self.__dict__, "_numpy": None}  # a worker process takes its own views

    def _twin(self) -> NumpyPolicyNet:
        twin = self.__dict__.get("_numpy")
        if twin is None:
            twin = self.__dict__["_numpy"] = NumpyPolicyNet(self.net)
        return twin

    def decide(self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`PolicyNet.decide`'s logits (to float rounding) through the numpy twin."""
        return torch.from_numpy(self._twin().logits(*(x.cpu().numpy() for x in (ego, neighbours, neighbour_mask))))

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        agents = tensordict.get("agents")
        legal_t = agents.get(ACTION_MASK_KEY[1])  # [*B, N, A]
        legal = legal_t.cpu().numpy()  # a rollout runs on the CPU; .cpu() is a no-op there
        slots = legal.shape[:-1]
        action = legal.argmax(-1).astype(np.int64)  # the first legal action: the only one where there is no choice
        log_prob = np.zeros(slots, np.float32)
        rows = np.flatnonzero(legal.sum(-1) > 1)  # the slots with a choice, flat
        if rows.size:
            sample = exploration_type() not in (ExplorationType.DETERMINISTIC, ExplorationType.MODE)
            noise = torch.empty(legal_t.shape).exponential_().numpy() if sample else None  # torch.multinomial's draw

            def take(x: np.ndarray) -> np.ndarray:  # [*B, N, ...] -> the rows with a choice [C, ...]
                return x.reshape(-1, *x.shape[len(slots) :])[rows]

            ego, neighbours, neighbour_mask, mask = (take(agents.get(key[1]).cpu().numpy()) for key in ACTOR_IN_KEYS)
            logits = np.where(mask[:, None], self._twin().logits(ego, neighbours, neighbour_mask), np.float32(0))
            # an empty slot's logits are zeros; the log-probabilities of the legal actions
            logits = np.where(take(legal), logits, np.float32(-np.inf))
            logits = logits - logits.max(-1, keepdims=True)
            logits = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
            probs = np.exp(logits)
            chosen = (probs / take(noise) if sample else probs).argmax(-1)
            action.reshape(-1)[rows] = chosen
            log_prob.reshape(-1)[rows] = logits[np.arange(rows.size), chosen]
        agents.set(ACTION_KEY[1], torch.from_numpy(action).to(legal_t.device))
        agents.set(LOG_PROB_KEY[1], torch.from_numpy(log_prob).to(legal_t.device))
        return tensordict


def _policy_net(policy: TensorDictModuleBase) -> PolicyNet | None:
    """The ``PolicyNet`` of an actor built by :func:`make_actor` (None for any other policy)."""
    if (
        isinstance(policy, ProbabilisticActor)
        and isinstance(policy.module[0], TensorDictModule)
        and isinstance(policy.module[0].module, PolicyNet)
        and list(policy.module[0].in_keys) == ACTOR_IN_KEYS
        and policy.module[1].distribution_class is MaskedCategorical
    ):
        return policy.module[0].module
    return None


def rollout_policy(policy: TensorDictModuleBase) -> TensorDictModuleBase:
    """The :class:`SamplingPolicy` of an actor built by :func:`make_actor`; any other policy (an
    algorithm registered with its own actor) as it is."""
    net = _policy_net(policy)
    return policy if net is None else SamplingPolicy(net)


def on_slots(actor: TensorDictModuleBase, tensordict: TensorDictBase, slots: torch.Tensor) -> TensorDictBase:
    """``tensordict`` for ``actor`` to compute the slots ``slots`` ``[*B, N]`` only (the decisions
    of a loss): a shallow copy whose ``("agents","mask")`` is ``slots``, for an actor built by
    :func:`make_actor` (its ``PolicyNet`` runs on the slots of that input, each slot's logits from
    its own observation); ``tensordict`` itself for any other actor.

    The logits at ``slots`` are the ones of the whole call (to float rounding), and the other slots'
    are zeros. A loss reads nothing else where every other active slot has one legal action: the
    ``MaskedCategorical`` then gives it log-probability 0, entropy 0 and zero gradients whatever
    its logits (the policy terms of a decision with one legal action). At the default scenario the
    decisions are ~17% of the active agent-steps.
    """
    if _policy_net(actor) is None:
        return tensordict
    out = tensordict.copy()  # the nested structure copied, no tensor: the caller's keys untouched
    out.set(ACTOR_IN_KEYS[3], slots)
    return out
