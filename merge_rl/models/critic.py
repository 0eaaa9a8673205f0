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
from torch.utils.checkpoint import checkpoint

from merge_rl.models.actor import ACTION_MASK_KEY, ACTOR_IN_KEYS
from merge_rl.models.attention import EntityAttention, ObservationEncoder, run_layers
from merge_rl.models.sizes import DEFAULT_SIZES, ModelSizes

#: Input keys of :class:`POCACritic`: the actor's keys, the actions and the legal actions.
CRITIC_IN_KEYS = [*ACTOR_IN_KEYS, ("agents", "action"), ACTION_MASK_KEY]


class POCACritic(nn.Module):
    """Group value and per-agent baselines over ``N`` agent slots.

    Inputs: ``ego [*B, N, E]``, ``neighbours [*B, N, K, F]``, ``neighbour_mask [*B, N, K]``,
    ``mask [*B, N]`` (active slots), ``action`` int64 ``[*B, N]``, optionally ``action_mask``
    ``[*B, N, A]`` (legal actions).
    Outputs of :meth:`forward`: ``V [*B, 1]`` (with no agent active: the learned value of an
    empty zone, one number) and
    ``b [*B, N, 1]`` (zero in inactive slots). Inactive slots never affect active outputs.
    ``b_i`` is the reference of agent i's policy-gradient term, and an agent with one legal action
    has none: given ``action_mask``, ``b`` is computed for the agents with a choice only (0 for the
    others; they stay in every other agent's set). At the default scenario that skips ~80% of the
    counterfactual sets (merged AVs drive on with one legal action).
    """

    def __init__(self, sizes: ModelSizes = DEFAULT_SIZES) -> None:
        super().__init__()
        hidden, self.n_actions = sizes.hidden, sizes.n_actions
        self.obs_encoder = ObservationEncoder.of(sizes)
        self.obs_action_encoder = ObservationEncoder.of(sizes, extra_ego=sizes.n_actions)
        self.agents = EntityAttention(hidden, hidden, sizes.heads)
        self.head = nn.Sequential(nn.Linear(hidden + 1, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def _pooled_head(self, pooled: torch.Tensor, count: torch.Tensor, n_slots: int) -> torch.Tensor:
        """``f``: ``pooled [..., H]`` and the active-agent count ``[..., 1]`` -> ``[..., 1]``."""
        frac = count.to(pooled.dtype) / n_slots  # active fraction n / N
        # no mask on the output: an empty zone has a learned value (AVs keep arriving), not an
        # absorbing zero (Cohen et al. 2021); its input is the all-masked pooling (zeros) and n/N = 0
        return run_layers(self.head, torch.cat([pooled, frac], -1))

    #: Buckets of steps for the set computations: a bucket's sets are padded to its most crowded
    #: step, so steps are sorted by their number ``n`` of active agents and cut into buckets of
    #: similar ``n``, chosen to minimise padded work (steps x n^2 pairs) plus
    #: ``bucket_overhead_pairs`` per bucket (the fixed cost of a bucket's small operations, ~300 in
    #: a counterfactual call and about as many in its backward pass, in pairs' worth of work;
    #: ``docs/throughput.md``); each bucket holds at most ``bucket_rows`` steps and
    #: ``bucket_pairs`` pairs (``None``: no limit). The outputs do not depend on the cut.
    bucket_rows: int | None = None
    bucket_pairs: int | None = 16384
    bucket_overhead_pairs: int = 2048
    #: Activation checkpointing of the counterfactual sets (``torch.utils.checkpoint``,
    #: non-reentrant): each bucket saves none of its sets' pair terms (per-head exponentials of every
    #: pair of active agents, the LayerNorm's input of every (deciding agent, member) pair) for the
    #: backward, only its gathered rows, and runs its sets again in the backward: the same outputs
    #: and gradients, for a second forward of the sets (``algo.checkpoint_counterfactual``).
    checkpoint_sets: bool = False

    def _bucket_sizes(self, sorted_counts: torch.Tensor) -> list[int]:
        """Rows per bucket over the ascending ``sorted_counts``: the best cut at the changes of
        ``n`` (dynamic programming over the distinct counts), each bucket split evenly if over a limit."""
        values, mult = torch.unique_consecutive(sorted_counts, return_counts=True)
        values, mult = [max(v, 1) for v in values.tolist()], mult.tolist()
        prefix = [0]
        for m in mult:
            prefix.append(prefix[-1] + m)
        cap_rows = self.bucket_rows or prefix[-1]
        cap_pairs = self.bucket_pairs or float("inf")

        def pieces(rows: int, n: int) -> int:
            over_pairs = -(-rows * n * n // cap_pairs) if cap_pairs != float("inf") else 1
            return min(rows, max(1, -(-rows // cap_rows), int(over_pairs)))  # a step is never cut

        best, cut = [0.0] + [float("inf")] * len(values), [0] * (len(values) + 1)
        for b in range(1, len(values) + 1):  # buckets end after distinct count b - 1
            n = values[b - 1]
            for a in range(b):
                rows = prefix[b] - prefix[a]
                cost = best[a] + pieces(rows, n) * self.bucket_overhead_pairs + rows * n * n
                if cost < best[b]:
                    best[b], cut[b] = cost, a
        sizes, b = [], len(values)
        while b:
            a = cut[b]
            rows = prefix[b] - prefix[a]
            k = pieces(rows, values[b - 1])
            sizes[:0] = [rows // k + (i < rows % k) for i in range(k)]
            b = a
        return sizes

    def value(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        """``V(s)`` ``[*B, 1]``."""
        return self._compute(ego, neighbours, neighbour_mask, mask, None)[0]

    def forward(
        self, ego, neighbours, neighbour_mask, mask, action, action_mask=None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V [*B, 1], b [*B, N, 1])``; ``b`` only where an active agent has a choice if ``action_mask``."""
        chooses = None if action_mask is None else mask & (action_mask.sum(-1) > 1)
        return self._compute(ego, neighbours, neighbour_mask, mask, action, chooses)

    def _project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The agent attention's entities ``x [M, H]`` projected row by row: ``h [M, H]``, ``qkv [M, 3H]``."""
        h = run_layers(self.agents.embed, x)
        return h, run_layers(self.agents.qkv, h)

    @staticmethod
    def _gather(projected: tuple[torch.Tensor, torch.Tensor], ids: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Projected rows laid out as sets ``ids [P]`` (one gather for all buckets)."""
        h, qkv = projected
        if not len(h):  # no active agent: every slot is padding
            return h.new_zeros(len(ids), h.shape[-1]), qkv.new_zeros(len(ids), qkv.shape[-1])
        return h[ids], qkv[ids]

    def _unpack(self, h: torch.Tensor, qkv: torch.Tensor, b: int, n: int) -> tuple[torch.Tensor, ...]:
        """One bucket's ``(h, q, k, v)`` ``[b, n, ...]`` (as :meth:`EntityAttention.project`)."""
        return (h.view(b, n, -1), *qkv.view(b, n, 3, self.agents.heads, -1).unbind(2))

    def _pooled_sets(self, own, other, mask: torch.Tensor, sets: torch.Tensor | None) -> torch.Tensor:
        """One bucket's pooled baselines' sets ``[a, H]`` from its gathered ``(h, qkv)`` rows: agent i's
        set holds entity ``j`` as ``g(o_i)`` if ``j == i`` else ``h(o_j, a_j)``, every active (or
        ``sets``) i at once."""
        b, n = mask.shape
        g, o = self._unpack(*own, b, n), self._unpack(*other, b, n)
        if sets is None:
            return self.agents.attend_counterfactual(g, o, mask)[mask]
        return self.agents.attend_counterfactual(g, o, mask, sets=sets)

    def _buckets(self, steps, counts, active_first, flat_mask, flat_chooses, flat_id):
        """Buckets over the ``steps`` (row indices), sorted by their ``counts`` of active agents:
        ``[(rows [b], n, slot index [b, n], mask [b, n], chooses [b, n])]`` and the ids ``[P]``
        (``flat_id`` of each bucket's slots, bucket after bucket) that lay the agents out as sets."""
        order = steps[torch.argsort(counts[steps], stable=True)]
        buckets = []
        for idx in order.split(self._bucket_sizes(counts[order])):
            n = max(int(counts[idx[-1]]), 1)  # the bucket's most active step (sorted)
            index = active_first[idx, :n]
            buckets.append((idx, n, index, flat_mask[idx].gather(1, index), flat_chooses[idx].gather(1, index)))
        ids = [flat_id[idx].gather(1, index).flatten() for idx, _, index, _, _ in buckets]
        return buckets, torch.cat(ids) if ids else flat_id.new_zeros(0)

    def _compute(self, ego, neighbours, neighbour_mask, mask, action, chooses=None):
        """``V`` and, with ``action``, ``b`` (of the ``chooses`` slots only, if given). Everything per
        agent (the two encoders and the agent attention's projections) runs once per agent row it is
        needed for, then one gather lays the rows out as sets: per bucket of steps
        (:attr:`bucket_pairs`), each step cut to the bucket's ``n`` most active slots, active first
        (the critic is permutation invariant and ignores empty slots). ``V`` needs the observation
        encoder of every active agent; the baselines only the steps where some agent has a set of
        its own (given ``chooses``: the steps with a choosing agent), so the observation-action
        encoder and the counterfactual sets run on those steps' agents only. Padding slots hold some
        active row's entity (masked out, zero gradient)."""
        lead, n_slots = mask.shape[:-1], mask.shape[-1]
        flat_mask = mask.reshape(-1, n_slots)
        flat_chooses = flat_mask if chooses is None else chooses.reshape(-1, n_slots)
        rows = flat_mask.shape[0]
        if rows == 0:
            empty = ego.new_zeros(*lead, 1)
            return empty, (None if action is None else ego.new_zeros(*lead, n_slots, 1))
        counts = flat_mask.sum(-1)
        active_first = torch.argsort((~flat_mask).to(torch.int8), dim=-1, stable=True)  # [R, N]
        flat_id = torch.zeros(flat_mask.shape, dtype=torch.long, device=mask.device)
        flat_id[flat_mask] = torch.arange(int(counts.sum()), device=mask.device)
        every_step = torch.arange(rows, device=mask.device)
        buckets, ids = self._buckets(every_step, counts, active_first, flat_mask, flat_chooses, flat_id)

        ego, neighbours, neighbour_mask = ego[mask], neighbours[mask], neighbour_mask[mask]  # [M, ...]
        own_rows = self._project(self.obs_encoder.rows(ego, neighbours, neighbour_mask))
        own = [t.split([len(idx) * n for idx, n, _, _, _ in buckets]) for t in self._gather(own_rows, ids)]
        pooled_v = [  # per bucket: [b, H]
            self.agents.attend(*self._unpack(own[0][k], own[1][k], len(idx), n), m)[1]
            for k, (idx, n, _, m, _) in enumerate(buckets)
        ]
        # the head once over every bucket's outputs, back in row order
        order = torch.cat([idx for idx, _, _, _, _ in buckets])
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(rows, device=order.device)
        value = self._pooled_head(torch.cat(pooled_v)[inverse], counts.unsqueeze(-1), n_slots).reshape(*lead, 1)
        if action is None:
            return value, None

        if chooses is None:  # every active agent's set: every step, the same buckets
            in_sets, own_ids, other_ids, b_buckets = flat_mask[flat_mask], ids, ids, buckets
        else:  # the steps with a choosing agent, their agents' rows only
            deciding = flat_chooses.any(-1)
            in_sets = deciding.unsqueeze(-1).expand_as(flat_mask)[flat_mask]  # [M]: the rows in those steps
            other_id = torch.zeros_like(flat_id)
            other_id[flat_mask & deciding.unsqueeze(-1)] = torch.arange(int(in_sets.sum()), device=mask.device)
            b_buckets, own_ids = self._buckets(
                deciding.nonzero().squeeze(-1), counts, active_first, flat_mask, flat_chooses, flat_id
            )
            other_ids = torch.cat(
                [other_id[idx].gather(1, index).flatten() for idx, _, index, _, _ in b_buckets] or [ids[:0]]
            )
            ego, neighbours, neighbour_mask = ego[in_sets], neighbours[in_sets], neighbour_mask[in_sets]
        onehot = nn.functional.one_hot(action[mask][in_sets], self.n_actions).to(ego.dtype)
        other_rows = self._project(
            self.obs_action_encoder.rows(torch.cat([ego, onehot], -1), neighbours, neighbour_mask)
        )
        sizes = [len(idx) * n for idx, n, _, _, _ in b_buckets]
        own = [t.split(sizes) for t in self._gather(own_rows, own_ids)]
        other = [t.split(sizes) for t in self._gather(other_rows, other_ids)]
        pooled_b = [other_rows[0][:0]]  # per bucket: the choosing agents' [a, H] (none: an empty graph)
        for k, (_, _, _, m, c) in enumerate(b_buckets):
            args = ((own[0][k], own[1][k]), (other[0][k], other[1][k]), m, None if chooses is None else c)
            if self.checkpoint_sets and torch.is_grad_enabled():  # run again in the backward, not saved
                pooled_b.append(checkpoint(self._pooled_sets, *args, use_reentrant=False))
            else:
                pooled_b.append(self._pooled_sets(*args))
        # the choosing agents' baselines, in the buckets' order, scattered to their (row, slot)
        slot = torch.cat([index[c] for _, _, index, _, c in b_buckets] or [ids[:0]])
        row = torch.cat([idx.unsqueeze(-1).expand_as(c)[c] for idx, _, _, _, c in b_buckets] or [ids[:0]])
        b = self._pooled_head(torch.cat(pooled_b), counts[row].unsqueeze(-1), n_slots)
        baseline = b.new_zeros(rows, n_slots, 1).index_put((row, slot), b)
        return value, baseline.reshape(*lead, n_slots, 1)


class _ValueOnly(nn.Module):
    """The value path of a :class:`POCACritic` (same parameters)."""

    def __init__(self, critic: POCACritic) -> None:
        super().__init__()
        self.critic = critic

    def forward(self, ego, neighbours, neighbour_mask, mask) -> torch.Tensor:
        return self.critic.value(ego, neighbours, neighbour_mask, mask)


def make_critic(*args, **kwargs) -> TensorDictModule:
    """``TensorDictModule`` over :data:`CRITIC_IN_KEYS` writing root ``"state_value"``
    ``[*B, 1]`` and ``("agents","baseline")`` ``[*B, N, 1]``; ``.module`` is the
    :class:`POCACritic` of these arguments (its own)."""
    return TensorDictModule(
        POCACritic(*args, **kwargs),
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
