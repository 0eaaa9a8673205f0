"""MA-POCA centralised critic: group value V(s) and counterfactual baselines b_i (Cohen et al. 2021).

One trunk serves both heads (Cohen et al. 2021, Sec. 4, Eq. 5-6 and Fig. 2):

* ``V(s) = f(RSA({g(o_j) : j active}), n/N)`` over the observations of all active agents;
* ``b_i(s, a_-i) = f(RSA({g(o_i)} + {h(o_j, a_j) : j != i active}), n/N)``: agent i's own action
  is marginalised out, the others' (observation, action) pairs stay in.

``g`` is an :class:`ObservationEncoder` over ``(ego, neighbours)``, ``h`` a second one whose ego
features carry the one-hot action; RSA is the shared :class:`EntityAttention` over agents; ``f``
the shared head fed the pooled encoding and the active-agent fraction ``n/N``. With a single
active agent both entity sets are ``{g(o_i)}``, hence ``b_i == V``. ``N`` is the number of slots
(``max_agents``), so it must stay fixed between training and evaluation.
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.models.actor import ACTOR_IN_KEYS
from merge_rl.models.attention import EntityAttention, ObservationEncoder, compact_slots, per_active

#: Input keys of :class:`POCACritic`: the actor's keys plus the actions.
CRITIC_IN_KEYS = [*ACTOR_IN_KEYS, ("agents", "action")]


class POCACritic(nn.Module):
    """Group value and per-agent baselines over ``N`` agent slots.

    Inputs: ``ego [*B, N, E]``, ``neighbours [*B, N, K, F]``, ``neighbour_mask [*B, N, K]``,
    ``mask [*B, N]`` (active slots), ``action`` int64 ``[*B, N]``.
    Outputs of :meth:`forward`: ``V [*B, 1]`` (with no agent active: the learned value of an
    empty zone, one number) and
    ``b [*B, N, 1]`` (zero in inactive slots). Inactive slots never affect active outputs.
    """

    def __init__(
        self, ego_dim: int = 3, neighbour_dim: int = 4, hidden: int = 128, heads: int = 4,
        n_actions: int = 2,
    ) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.obs_encoder = ObservationEncoder(ego_dim, neighbour_dim, hidden, heads)
        self.obs_action_encoder = ObservationEncoder(ego_dim + n_actions, neighbour_dim, hidden, heads)
        self.agents = EntityAttention(hidden, hidden, heads)
        self.head = nn.Sequential(nn.Linear(hidden + 1, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def _head(self, entities: torch.Tensor, mask: torch.Tensor, n_slots: int) -> torch.Tensor:
        """``entities [..., n, H]``, ``mask [..., n]`` -> ``[..., 1]``."""
        _, pooled = self.agents(entities, mask)
        return self._pooled_head(pooled, mask, n_slots)

    def _pooled_head(self, pooled: torch.Tensor, mask: torch.Tensor, n_slots: int) -> torch.Tensor:
        frac = mask.sum(-1, keepdim=True).to(pooled.dtype) / n_slots  # active fraction n / N
        # no mask on the output: an empty zone has a learned value (AVs keep arriving), not an
        # absorbing zero (Cohen et al. 2021); its input is the all-masked pooling (zeros) and n/N = 0
        return self.head(torch.cat([pooled, frac], -1))

    #: rows (steps) per set computation: the sets of a call are padded to its most crowded step, so
    #: steps are sorted by their number of active agents and computed in buckets of this many
    #: (same outputs); ``None`` computes every row in one call
    bucket_rows: int | None = 32

    def _bucketed(self, fn, mask: torch.Tensor, *xs: torch.Tensor):
        """``fn(mask, *xs)`` on rows of similar agent counts; outputs ``[R, ...]`` back in row order."""
        lead = mask.shape[:-1]
        mask, xs = mask.reshape(-1, mask.shape[-1]), [x.reshape(-1, *x.shape[len(lead):]) for x in xs]
        rows = mask.shape[0]
        if self.bucket_rows is None or rows <= self.bucket_rows:
            outs = fn(mask, *xs)
        else:
            order = torch.argsort(mask.sum(-1), stable=True)
            parts = [fn(mask[idx], *(x[idx] for x in xs)) for idx in order.split(self.bucket_rows)]
            inverse = torch.empty_like(order)
            inverse[order] = torch.arange(rows, device=order.device)
            outs = tuple(torch.cat(col)[inverse] for col in zip(*parts))
        return tuple(o.reshape(*lead, *o.shape[1:]) for o in outs)

    def value(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        """``V(s)`` ``[*B, 1]``."""
        return self._bucketed(lambda m, *x: (self._value(*x, m),), mask, ego, neighbours, neighbour_mask)[0]

    def forward(self, ego, neighbours, neighbour_mask, mask, action) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V [*B, 1], b [*B, N, 1])``."""
        return self._bucketed(lambda m, *x: self._forward(*x[:3], m, x[3]), mask, ego, neighbours,
                              neighbour_mask, action)

    def _value(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        n_slots = mask.shape[-1]
        mask, (ego, neighbours, neighbour_mask), _ = compact_slots(mask, ego, neighbours, neighbour_mask)
        obs = per_active(self.obs_encoder, mask, ego, neighbours, neighbour_mask)
        return self._head(obs, mask, n_slots)

    def _forward(self, ego, neighbours, neighbour_mask, mask, action) -> tuple[torch.Tensor, torch.Tensor]:
        n_slots = mask.shape[-1]
        # the critic is permutation invariant and ignores empty slots: work on the active ones
        mask, (ego, neighbours, neighbour_mask, action), index = compact_slots(
            mask, ego, neighbours, neighbour_mask, action)
        obs = per_active(self.obs_encoder, mask, ego, neighbours, neighbour_mask)  # [*B, n, H]
        onehot = nn.functional.one_hot(torch.where(mask, action, torch.zeros_like(action)), self.n_actions)
        obs_act = per_active(self.obs_action_encoder, mask, torch.cat([ego, onehot.to(ego.dtype)], -1),
                             neighbours, neighbour_mask)  # [*B, n, H]
        # Agent i's set: entity j is g(o_i) if j == i else h(o_j, a_j). Entities are projected
        # once per agent, then one set is assembled per *active* agent (rows ``[M, n, ...]``):
        # the same maths as attending over every slot's set, at M / (B * N) of the cost.
        own, other = self.agents.project(obs, mask), self.agents.project(obs_act, mask)
        active = mask.nonzero(as_tuple=True)  # M active (sample, slot) pairs
        sample, slot = active[:-1], active[-1]
        rows = []
        for a, b in zip(own, other):
            r = b[sample]  # [M, n, ...]: the others' (obs, action) entities of that sample
            r[torch.arange(len(slot)), slot] = a[active]  # ... with agent i's own obs entity
            rows.append(r)
        rows_mask = mask[sample]  # [M, n]
        _, pooled = self.agents.attend(*rows, rows_mask)  # [M, H]
        baseline = obs.new_zeros(*mask.shape[:-1], n_slots, 1)
        baseline[(*sample, index[active])] = self._pooled_head(pooled, rows_mask, n_slots)
        return self._head(obs, mask, n_slots), baseline


class _ValueOnly(nn.Module):
    """The value path of a :class:`POCACritic` (same parameters)."""

    def __init__(self, critic: POCACritic) -> None:
        super().__init__()
        self.critic = critic

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        return self.critic.value(ego, neighbours, neighbour_mask, mask)


def make_critic(
    ego_dim: int = 3, neighbour_dim: int = 4, hidden: int = 128, heads: int = 4,
    n_actions: int = 2,
) -> TensorDictModule:
    """``TensorDictModule`` over :data:`CRITIC_IN_KEYS` writing root ``"state_value"``
    ``[*B, 1]`` and ``("agents","baseline")`` ``[*B, N, 1]``; ``.module`` is the
    :class:`POCACritic`."""
    return TensorDictModule(
        POCACritic(ego_dim, neighbour_dim, hidden, heads, n_actions),
        in_keys=list(CRITIC_IN_KEYS),
        out_keys=["state_value", ("agents", "baseline")],
    )


def make_value_module(critic: POCACritic | TensorDictModule) -> TensorDictModule:
    """Value-only ``TensorDictModule`` sharing ``critic``'s parameters: reads
    :data:`~merge_rl.models.actor.ACTOR_IN_KEYS` (no actions), writes ``"state_value"`` ``[*B, 1]``.
    Apply it to ``td["next"]`` for ``V(s_{t+1})``."""
    if isinstance(critic, TensorDictModule):
        critic = critic.module
    return TensorDictModule(_ValueOnly(critic), in_keys=list(ACTOR_IN_KEYS), out_keys=["state_value"])
