"""Masked entity attention, shared by the actor and the critic.

The residual self-attention (RSA) block of MA-POCA (Cohen et al. 2021, "On the Use and Misuse of
Absorbing States in Multi-agent Reinforcement Learning", Sec. 4, Fig. 2): embed each entity,
``x = LayerNorm(h + MHA(h, h, h; mask))``, then pool with a masked mean. Masked entities never
reach an active output: their inputs are zeroed, their keys get a large negative (finite) logit
and their attention weights are multiplied by zero, so an all-masked set pools to zeros with
finite gradients instead of NaN.
"""

from __future__ import annotations

import torch
from torch import nn

from merge_rl.models.sizes import ModelSizes


def zero_inactive(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x`` ``[*B, N, ...]`` with the entries where ``mask`` ``[*B, N]`` is False zeroed."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return torch.where(m, x, torch.zeros_like(x))


def masked_set_mean(x: torch.Tensor, mask: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """The mean feature vector of a set's members: ``x`` over ``dim`` where ``mask`` is True; zeros
    when nothing is. A product with the mask (NaN-free inputs only; cf. the losses'
    :func:`merge_rl.objectives.poca.selected_mean`, which reduces over entries and keeps NaN out).

    Args:
        x: ``[..., S, H]`` values (``dim`` indexes ``S``).
        mask: ``[..., S]`` bool.
    Returns:
        ``[..., H]``.
    """
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(dim) / m.sum(dim).clamp_min(1.0)


def run_layers(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``module(x)`` for the layers these models are made of (``Linear``, ``ReLU``, ``LayerNorm``
    and ``Sequential`` chains of them) as plain functional calls, the same operations.

    Why: a rollout step runs each layer on a handful of rows, where ``nn.Module.__call__``'s own
    cost (hook checks, dispatch) is of the order of the layer's. With the unpacked attention, the
    actor's rollout path is 1.16x faster than its forward at the cooperative scenario
    (``benchmarks/policy_latency.py``). Other modules are called as usual.
    """
    if isinstance(module, nn.Linear):
        return nn.functional.linear(x, module.weight, module.bias)
    if isinstance(module, nn.ReLU):
        return nn.functional.relu(x)
    if isinstance(module, nn.LayerNorm):
        return nn.functional.layer_norm(x, module.normalized_shape, module.weight, module.bias, module.eps)
    if isinstance(module, nn.Sequential):
        for layer in module:
            x = run_layers(layer, x)
        return x
    return module(x)


def _under_vmap(x: torch.Tensor) -> bool:
    try:
        return torch._C._functorch.is_batchedtensor(x)
    except AttributeError:  # pragma: no cover - older or newer PyTorch without the check
        return False


def _einsum_attention(q, k, v, mask):
    """The same attention as :func:`fused_attention` in plain operations (vmap-able)."""
    logits = torch.einsum("...qhd,...khd->...hqk", q, k) * q.shape[-1] ** -0.5
    key_mask = mask.unsqueeze(-2).unsqueeze(-2)  # [..., 1, 1, S]
    logits = logits.masked_fill(~key_mask, torch.finfo(logits.dtype).min)
    weights = logits.softmax(-1) * key_mask.to(logits.dtype)  # exact zeros at masked keys
    return torch.einsum("...hqk,...khd->...qhd", weights, v)


#: :func:`fused_attention` packs small sets into groups of at least this many entities
GROUP_ENTITIES = 16


def _group(size: int) -> int:
    """Sets of ``size`` entities per packed set in :func:`fused_attention`."""
    return -(-GROUP_ENTITIES // max(size, 1))


def fused_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor, pack: bool = True
) -> torch.Tensor:
    """``softmax(q k^T / sqrt(d)) v`` per set and head, masked keys at weight 0 (PyTorch's fused
    ``scaled_dot_product_attention``); ``q, k, v`` ``[..., S, heads, d]``, ``mask`` ``[..., S]``.

    A set with no active entity attends to all of them instead (finite; callers zero it). Small
    sets (the neighbours: S = 4 to 6) are packed ``g`` to one with a block-diagonal mask, so that
    the kernel runs on ``g``-times fewer, larger sets: its cost is per set and head at these sizes
    (measured 1.6x faster for 4,203 sets of 4, fwd + bwd), the outputs are the same. ``pack=False``
    skips that: for the few sets of a rollout step, the packing's own operations cost more.
    """
    if _under_vmap(q):  # the fused kernel has no vmap rule (TorchRL's GAE vmaps value networks)
        return _einsum_attention(q, k, v, mask)
    lead, size = mask.shape[:-1], mask.shape[-1]
    key_ok = mask | ~mask.any(-1, keepdim=True)
    rows = key_ok.numel() // max(size, 1)
    group = _group(size)
    if not pack or group < 2 or rows < 2 * group:
        att = nn.functional.scaled_dot_product_attention(
            q.transpose(-3, -2), k.transpose(-3, -2), v.transpose(-3, -2), attn_mask=key_ok.unsqueeze(-2).unsqueeze(-2)
        )
        return att.transpose(-3, -2)
    heads, d = q.shape[-2:]
    pad = -rows % group
    q, k, v = (x.reshape(rows, size, heads, d) for x in (q, k, v))
    key_ok = key_ok.reshape(rows, size)
    if pad:
        q, k, v = (torch.cat([x, x.new_zeros(pad, size, heads, d)]) for x in (q, k, v))
        key_ok = torch.cat([key_ok, key_ok.new_ones(pad, size)])
    packed = (rows + pad) // group
    same_set = torch.arange(group, device=mask.device).repeat_interleave(size)
    attn_mask = (same_set[:, None] == same_set) & key_ok.reshape(packed, 1, group * size)  # [P, L, L]
    q, k, v = (x.reshape(packed, group * size, heads, d).transpose(1, 2) for x in (q, k, v))
    att = nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask.unsqueeze(1))
    return att.transpose(1, 2).reshape(rows + pad, size, heads, d)[:rows].reshape(*lead, size, heads, d)


class EntityAttention(nn.Module):
    """Embed a set of entities, one residual masked multi-head self-attention, masked mean pool.

    Args:
        in_dim: features per entity.
        hidden: embedding width ``H`` (divisible by ``heads``).
        heads: attention heads.

    ``forward(x [..., S, in_dim], mask [..., S] bool)`` returns ``(out [..., S, H], pooled
    [..., H])``; ``out`` is zero at masked entities, ``pooled`` is zero when all are masked.
    """

    def __init__(self, in_dim: int, hidden: int = 64, heads: int = 4) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden={hidden} must be divisible by heads={heads}")
        self.heads = heads
        self.embed = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU())
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.proj = nn.Linear(hidden, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, pack: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``pack=False``: no packing of small sets in :func:`fused_attention` (rollouts: few sets)."""
        rows, size = x.shape[0], mask.shape[-1]
        pad = -rows % _group(size) if pack and x.ndim == 3 and rows and not _under_vmap(x) else 0
        if pad:  # whole groups for fused_attention: pad the raw inputs here, not q, k and v there
            x = torch.cat([x, x.new_zeros(pad, *x.shape[1:])])
            mask = torch.cat([mask, mask.new_zeros(pad, size)])
            out, pooled = self.attend(*self.project(x, mask), mask)
            return out[:rows], pooled[:rows]
        return self.attend(*self.project(x, mask), mask, pack)

    def project(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """Per-entity embedding ``h [..., S, H]`` and ``q, k, v [..., S, heads, H/heads]``.

        Row-wise, so a caller that assembles many sets from the same entities (the POCA
        baselines) projects each entity once and gathers, instead of once per set. ``mask``
        zeroes the inputs of masked entities first; ``None``: every row is an active entity.
        """
        h = run_layers(self.embed, x if mask is None else torch.where(mask.unsqueeze(-1), x, torch.zeros_like(x)))
        q, k, v = run_layers(self.qkv, h).unflatten(-1, (3, self.heads, -1)).unbind(-3)
        return h, q, k, v

    def attend(self, h, q, k, v, mask: torch.Tensor, pack: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked residual self-attention over the set, LayerNorm, masked mean pool."""
        keep = mask.unsqueeze(-1)
        att = fused_attention(q, k, v, mask, pack).flatten(-2)  # [..., S, H]
        out = run_layers(self.norm, h + run_layers(self.proj, att))
        out = torch.where(keep, out, torch.zeros_like(out))
        return out, masked_set_mean(out, mask)

    def attend_counterfactual(self, own, other, mask: torch.Tensor, sets: torch.Tensor | None = None) -> torch.Tensor:
        """Pooled outputs ``[B, S, H]`` of the ``S`` sets ``X_i = {own_i} + {other_j : j != i}``.

        ``sets`` ``[B, S]`` (bool): compute only these sets' outputs and return them ``[P, H]``, in
        the order of ``sets.nonzero()`` (the baselines an update uses: a set's ``O(S H)`` pair work
        is spent only where it is asked for).

        ``own`` and ``other`` are :meth:`project` outputs ``[B, S, ...]`` of the same ``S``
        entities, ``mask`` ``[B, S]`` the active ones. Row ``i`` is ``attend(*X_i, mask)[1]``
        (the POCA baseline's set of agent i: its observation alone, the others' observation-action
        pairs), up to float rounding, without building a set or any ``[S, S, S]`` tensor:

        * query ``j == i`` (the own entity): one softmax over its ``S`` logits, as in :meth:`attend`;
        * query ``j != i`` sees the logits of row ``j`` of the other-other logits except that key
          ``i`` is replaced by the own entity ``i``. Its softmax is assembled from the row's sums
          ``sum_l e^(L_jl - t) (1, v_l)`` minus key i's term plus the own key's, with ``t`` the
          row's largest logit, or the second largest when key i is the largest (whose sum is then
          taken without it): the kept maximal term makes every denominator >= 1, so nothing
          cancels or under/overflows. The value projection is linear, so it is applied to those
          per-row sums and per-entity values first, and each pair's input to the LayerNorm is a
          ``2 heads + 1``-term combination of ``H``-vectors (one thin matmul for the ``j`` terms,
          one for the ``i`` terms) instead of an ``H x H`` product.

        The asked-for sets are laid out per row, ``[B, r]`` (``r``: the most sets of a row, padding
        after a row's last set), so that every pair term indexes the row's own tensors instead of
        a per-set copy of them: what the backward keeps is ``heads``-wide per pair of active
        agents (two exponentials and a mask) and, per (set, member) pair, the LayerNorm's input and
        output and ``4 heads + 1`` coefficients (``benchmarks/critic_saved_bytes.py``).

        Work is ``O(S^2 H)`` per row (the pairs' LayerNorm), against ``O(S^3 H)`` for ``S`` calls of
        :meth:`attend`. A masked ``i`` gives a finite row (its set holds only the others); callers
        drop it.
        """
        hg, qg, kg, vg = own
        hh, qh, kh, vh = other
        rows, size = mask.shape
        heads, d = qh.shape[-2:]
        hidden = hg.shape[-1]
        scale, low = d**-0.5, torch.finfo(hg.dtype).min
        slots = torch.arange(size, device=mask.device)
        if sets is None:
            at = slots.expand(rows, size)  # [B, r]: the agent of each set, every one
        else:
            bb, ii = sets.nonzero(as_tuple=True)  # the asked-for sets, row-major
            if not len(bb):
                return hg.new_zeros(0, hidden)
            rank = sets.cumsum(-1)[bb, ii] - 1  # each set's place in its row
            at = torch.zeros(rows, int(rank.max()) + 1, dtype=torch.long, device=mask.device)
            at[bb, rank] = ii

        def of_sets(x: torch.Tensor) -> torch.Tensor:  # [B, S, ...] -> the sets' agents' [B, r, ...]
            return x.gather(1, at.reshape(*at.shape, *(1,) * (x.ndim - 2)).expand(*at.shape, *x.shape[2:]))

        hg_s, qg_s, kg_s, vg_s, vh_s, mask_s = (of_sets(x) for x in (hg, qg, kg, vg, vh, mask))
        key_ok = mask[:, None, None, :]  # [B, 1, 1, l]
        count = mask.sum(-1).clamp_min(1).to(hg.dtype)  # the mean's denominator, [B]
        own_slot = at[:, None, :, None]  # [B, 1, r, 1]

        # own queries (j == i): keys other_l (l != i) and own_i
        lq = torch.einsum("bihd,blhd->bhil", qg_s, kh) * scale  # [B, heads, r, l]
        l_gg = (qg_s * kg_s).sum(-1).transpose(1, 2) * scale  # [B, heads, r]
        wq = torch.where(own_slot == slots, l_gg.unsqueeze(-1), lq).masked_fill(~key_ok, low).softmax(-1)
        w_own = wq.gather(-1, own_slot.expand(rows, heads, -1, 1))  # [B, heads, r, 1]: weight of own_i
        att_own = wq @ vh.transpose(1, 2) + w_own * (vg_s - vh_s).transpose(1, 2)  # [B, heads, r, d]
        x_own = hg_s + run_layers(self.proj, att_own.transpose(1, 2).flatten(-2))  # [B, r, H]
        pooled = run_layers(self.norm, x_own) * (mask_s / count[:, None]).unsqueeze(-1).to(hg.dtype)
        if size == 1:
            return pooled if sets is None else pooled[bb, rank]

        # other queries j != i: row j of the other-other logits with key i replaced by own_i
        logits = (torch.einsum("bjhd,blhd->bhjl", qh, kh) * scale).masked_fill(~key_ok, low)  # [B, heads, j, l]
        top = logits.detach().topk(2, -1)  # shifts: the result does not depend on them
        t1, t2, first = top.values[..., 0], top.values[..., 1], top.indices[..., 0]  # [B, heads, j]
        t2 = torch.where(t2 > low, t2, t1)  # fewer than two active keys
        # e^(low - shift) is 0 at masked keys; a row without an active key takes shift 0
        e1 = (logits - torch.where(t1 > low, t1, 0).unsqueeze(-1)).exp()  # <= 1, 1 at the largest
        without_first = logits.masked_fill(slots == first.unsqueeze(-1), low)
        e2 = (without_first - torch.where(t2 > low, t2, 0).unsqueeze(-1)).exp()  # <= 1, the largest left out
        sum1, sum2 = e1.sum(-1).unsqueeze(-2), e2.sum(-1).unsqueeze(-2)  # [B, heads, 1, j]
        # the value projection per head, W_h [H, d], applied before the combination
        vhT = vh.transpose(1, 2)  # [B, heads, S, d]
        w = self.proj.weight.view(hidden, heads, d)
        p_j = torch.einsum("bhjkd,ghd->bjhkg", torch.stack([e1 @ vhT, e2 @ vhT], -2), w)  # [B, j, heads, 2, H]
        terms = 2 * heads
        val_j = torch.cat([p_j.reshape(rows, size, terms, hidden), (hh + self.proj.bias).unsqueeze(-2)], -2)
        # every (set i, query j) at once: [B, heads, r, j]
        own_key = torch.einsum("bjhd,bihd->bhij", qh, kg_s) * scale
        own_key = own_key.masked_fill(~mask_s[:, None, :, None], low)
        e1_ji = e1.gather(-1, at[:, None, None, :].expand(rows, heads, size, -1)).transpose(-1, -2)  # e1[j, i]
        is_first = first.unsqueeze(-2) == own_slot  # key i is row j's largest
        t = torch.where(is_first, t2.unsqueeze(-2), t1.unsqueeze(-2))
        valid = (mask[:, None, :] & (slots != at.unsqueeze(-1))).unsqueeze(1)  # [B, 1, r, j]: another agent j
        shift = torch.maximum(t, own_key.detach())
        others, own_w = (t - shift).exp(), (own_key - shift).exp()  # scale of the others' sums, own key's weight
        den = others * torch.where(is_first, sum2, sum1 - e1_ji) + own_w  # >= 1 where valid
        s = others / torch.where(valid, den, 1)
        zero = torch.zeros_like(s)
        coef_j = torch.stack([torch.where(is_first, zero, s), torch.where(is_first, s, zero)], -1)  # on sums 1, 2
        coef_i = torch.stack([torch.where(is_first, zero, -s * e1_ji), own_w / torch.where(valid, den, 1)], -1)
        weights = (valid.squeeze(1) / count[:, None, None]).to(hg.dtype)  # [B, r, j]
        p_i = torch.einsum("bihkd,ghd->bihkg", torch.stack([vh_s, vg_s], -2), w)  # [B, r, heads, 2, H]
        n_sets = at.shape[1]
        coef_j = torch.cat(
            [coef_j.permute(0, 3, 2, 1, 4).reshape(rows, size, n_sets, terms), coef_j.new_ones(rows, size, n_sets, 1)],
            -1,
        )  # [B, j, r, 2 heads + 1]
        x = coef_i.permute(0, 2, 3, 1, 4).reshape(rows, n_sets, size, terms) @ p_i.reshape(
            rows, n_sets, terms, hidden
        ) + (coef_j @ val_j).transpose(1, 2)  # [B, r, j, H]: residual + projected attention
        pooled = pooled + (weights.unsqueeze(-2) @ run_layers(self.norm, x)).squeeze(-2)
        return pooled if sets is None else pooled[bb, rank]


class ObservationEncoder(nn.Module):
    """One vector per agent from its ego features and its attention-pooled neighbours.

    ``ReLU(Linear([MLP(ego), EntityAttention(neighbours).pooled]))``.

    Args:
        ego_dim: ego features ``E``.
        neighbour_dim: features per neighbour ``F``.
        hidden: output width ``H``.
        heads: attention heads over neighbours.
        neighbour_hidden: width of the neighbour attention (``None``: ``hidden``). A neighbour
            has 4 features; at ``hidden`` its per-entity projections are a large part of the
            critic's cost, so a narrower one makes the update cheaper (``benchmarks/profile_update.py``).

    ``forward(ego [..., E], neighbours [..., K, F], neighbour_mask [..., K])`` -> ``[..., H]``.
    """

    @classmethod
    def of(cls, sizes: ModelSizes, extra_ego: int = 0) -> ObservationEncoder:
        """The encoder of a model of ``sizes``, its ego row ``extra_ego`` features wider (the critic's
        observation-action encoder takes the one-hot action there)."""
        return cls(sizes.ego_dim + extra_ego, sizes.neighbour_dim, sizes.hidden, sizes.heads, sizes.neighbour_hidden)

    def __init__(
        self, ego_dim: int, neighbour_dim: int, hidden: int = 64, heads: int = 4, neighbour_hidden: int | None = None
    ) -> None:
        super().__init__()
        width = neighbour_hidden or hidden
        self.ego = nn.Sequential(nn.Linear(ego_dim, hidden), nn.ReLU())
        self.neighbours = EntityAttention(neighbour_dim, width, heads)
        self.out = nn.Sequential(nn.Linear(hidden + width, hidden), nn.ReLU())

    def forward(
        self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor, pack: bool = True
    ) -> torch.Tensor:
        """``pack=False``: the rollout path (:meth:`EntityAttention.forward`)."""
        _, pooled = self.neighbours(neighbours, neighbour_mask, pack)
        return run_layers(self.out, torch.cat([run_layers(self.ego, ego), pooled], dim=-1))

    def rows(self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` on rows ``[M, ...]``, attending only for the agents that see a neighbour
        (the others pool to zeros, as in :meth:`forward`). Data-dependent shapes: not under vmap."""
        seen = neighbour_mask.any(-1)
        if bool(seen.all()):
            return self(ego, neighbours, neighbour_mask)
        pooled = per_active(lambda n, m: self.neighbours(n, m)[1], seen, neighbours, neighbour_mask)
        return run_layers(self.out, torch.cat([run_layers(self.ego, ego), pooled], dim=-1))


def per_active(fn, mask: torch.Tensor, *xs: torch.Tensor) -> torch.Tensor:
    """``fn`` applied to the active rows only, scattered back with zeros elsewhere.

    ``xs[k]`` is ``[*B, N, ...]``, ``mask`` ``[*B, N]``; ``fn`` maps ``[M, ...]`` row batches to
    ``[M, H]``. Most slots are empty at any step (padding), so per-agent networks (encoders,
    actor) run on ``M = mask.sum()`` rows instead of ``B * N``: same outputs, fewer FLOPs.
    """
    out = fn(*(x[mask] for x in xs))
    full = out.new_zeros(*mask.shape, *out.shape[1:])
    full[mask] = out
    return full


def compact_slots(mask: torch.Tensor, *xs: torch.Tensor):
    """Move active slots first and drop the slots that are empty in every row.

    Returns ``(mask [*B, n], xs' [*B, n, ...], index [*B, n])`` with ``n`` the largest number
    of active slots in the batch; ``index`` maps compacted slots back (scatter with it). Set
    functions that are permutation invariant and ignore masked entities (the critic) give the
    same outputs on the compacted set, at ``(n / N)^2`` of the attention cost.
    """
    n = max(int(mask.sum(-1).max()) if mask.numel() else 0, 1)
    index = torch.argsort((~mask).to(torch.int8), dim=-1, stable=True)[..., :n]
    gather = [
        x.gather(
            mask.ndim - 1,
            index.reshape(*index.shape, *(1,) * (x.ndim - mask.ndim)).expand(*index.shape, *x.shape[mask.ndim :]),
        )
        for x in xs
    ]
    return mask.gather(-1, index), gather, index
