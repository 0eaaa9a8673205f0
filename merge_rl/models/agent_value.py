"""Per-agent value networks of the MAPPO / IPPO ablations (POCA's critic is :mod:`merge_rl.models.critic`)."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.models.actor import ACTOR_IN_KEYS
from merge_rl.models.attention import (
    EntityAttention,
    ObservationEncoder,
    _under_vmap,
    compact_slots,
    per_active,
    zero_inactive,
)
from merge_rl.models.sizes import DEFAULT_SIZES, ModelSizes


class AgentValueNet(nn.Module):
    """Per-agent value ``V_i`` ``[*B, N, 1]`` (zero in inactive slots).

    ``centralised=True``: ``V_i = f(RSA_i({g(o_j): j active}), n/N)`` (agent i's output of the
    masked attention over all active agents); ``False``: ``V_i = f(g(o_i))``.
    Inputs as :class:`~merge_rl.models.actor.PolicyNet`.

    Most slots are padding (experiment=cooperative: 8-11 of 48 active), so outside ``vmap``
    (TorchRL's GAE) the encoder runs on the active rows only and the agent attention on each
    step's slots compacted to the most crowded step's count, active first: the same outputs (the
    attention is permutation invariant and ignores masked entities), a fraction of the work.
    """

    def __init__(self, sizes: ModelSizes = DEFAULT_SIZES, centralised: bool = True) -> None:
        super().__init__()
        hidden = sizes.hidden
        self.encoder = ObservationEncoder.of(sizes)
        self.agents = EntityAttention(hidden, hidden, sizes.heads) if centralised else None
        width = hidden + 1 if centralised else hidden
        self.head = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        if _under_vmap(ego):  # data-dependent shapes are not allowed: every slot
            return self._values(ego, neighbours, neighbour_mask, mask, mask.shape[-1], self.encoder)
        lead, n_slots = mask.shape[:-1], mask.shape[-1]
        flat = [x.reshape(-1, n_slots, *x.shape[len(lead) + 1 :]) for x in (ego, neighbours, neighbour_mask)]
        compact, flat, index = compact_slots(mask.reshape(-1, n_slots), *flat)
        values = self._values(*flat, compact, n_slots, lambda *rows: per_active(self.encoder.rows, compact, *rows))
        out = values.new_zeros(compact.shape[0], n_slots, 1).scatter(1, index.unsqueeze(-1), values)
        return out.reshape(*lead, n_slots, 1)

    def _values(self, ego, neighbours, neighbour_mask, mask, n_slots: int, encode) -> torch.Tensor:
        h = encode(zero_inactive(ego, mask), zero_inactive(neighbours, mask), neighbour_mask)
        if self.agents is not None:
            h, _ = self.agents(h, mask)
            frac = mask.sum(-1, keepdim=True).to(h.dtype) / n_slots  # active fraction n / N
            h = torch.cat([h, frac.unsqueeze(-1).expand(*h.shape[:-1], 1)], -1)
        return zero_inactive(self.head(h), mask)


def make_agent_value_network(*args, **kwargs) -> TensorDictModule:
    """``TensorDictModule`` over the actor's keys writing ``("agents","state_value")`` ``[*B, N, 1]``;
    ``.module`` is the :class:`AgentValueNet` of these arguments (its own)."""
    return TensorDictModule(
        AgentValueNet(*args, **kwargs),
        in_keys=list(ACTOR_IN_KEYS),
        out_keys=[("agents", "state_value")],
    )
