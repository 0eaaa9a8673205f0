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


def zero_inactive(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x`` ``[*B, N, ...]`` with the entries where ``mask`` ``[*B, N]`` is False zeroed."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return torch.where(m, x, torch.zeros_like(x))


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Mean of ``x`` over ``dim`` where ``mask`` is True; zeros when nothing is.

    Args:
        x: ``[..., S, H]`` values (``dim`` indexes ``S``).
        mask: ``[..., S]`` bool.
    Returns:
        ``[..., H]``.
    """
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(dim) / m.sum(dim).clamp_min(1.0)


class EntityAttention(nn.Module):
    """Embed a set of entities, one residual masked multi-head self-attention, masked mean pool.

    Args:
        in_dim: features per entity.
        hidden: embedding width ``H`` (divisible by ``heads``).
        heads: attention heads.

    ``forward(x [..., S, in_dim], mask [..., S] bool)`` returns ``(out [..., S, H], pooled
    [..., H])``; ``out`` is zero at masked entities, ``pooled`` is zero when all are masked.
    """

    def __init__(self, in_dim: int, hidden: int = 128, heads: int = 4) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden={hidden} must be divisible by heads={heads}")
        self.heads = heads
        self.embed = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU())
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.proj = nn.Linear(hidden, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.attend(*self.project(x, mask), mask)

    def project(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Per-entity embedding ``h [..., S, H]`` and ``q, k, v [..., S, heads, H/heads]``.

        Row-wise, so a caller that assembles many sets from the same entities (the POCA
        baselines) projects each entity once and gathers, instead of once per set.
        """
        h = self.embed(torch.where(mask.unsqueeze(-1), x, torch.zeros_like(x)))
        q, k, v = self.qkv(h).unflatten(-1, (3, self.heads, -1)).unbind(-3)
        return h, q, k, v

    def attend(self, h, q, k, v, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked residual self-attention over the set, LayerNorm, masked mean pool."""
        keep = mask.unsqueeze(-1)
        logits = torch.einsum("...qhd,...khd->...hqk", q, k) * q.shape[-1] ** -0.5
        key_mask = mask.unsqueeze(-2).unsqueeze(-2)  # [..., 1, 1, S]
        logits = logits.masked_fill(~key_mask, torch.finfo(logits.dtype).min)
        weights = logits.softmax(-1) * key_mask.to(logits.dtype)  # exact zeros at masked keys
        att = torch.einsum("...hqk,...khd->...qhd", weights, v).flatten(-2)  # [..., S, H]
        out = self.norm(h + self.proj(att))
        out = torch.where(keep, out, torch.zeros_like(out))
        return out, masked_mean(out, mask)


class ObservationEncoder(nn.Module):
    """One vector per agent from its ego features and its attention-pooled neighbours.

    ``ReLU(Linear([MLP(ego), EntityAttention(neighbours).pooled]))``.

    Args:
        ego_dim: ego features ``E``.
        neighbour_dim: features per neighbour ``F``.
        hidden: output width ``H``.
        heads: attention heads over neighbours.

    ``forward(ego [..., E], neighbours [..., K, F], neighbour_mask [..., K])`` -> ``[..., H]``.
    """

    def __init__(self, ego_dim: int, neighbour_dim: int, hidden: int = 128, heads: int = 4) -> None:
        super().__init__()
        self.ego = nn.Sequential(nn.Linear(ego_dim, hidden), nn.ReLU())
        self.neighbours = EntityAttention(neighbour_dim, hidden, heads)
        self.out = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())

    def forward(
        self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor
    ) -> torch.Tensor:
        _, pooled = self.neighbours(neighbours, neighbour_mask)
        return self.out(torch.cat([self.ego(ego), pooled], dim=-1))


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
    gather = [x.gather(mask.ndim - 1, index.reshape(*index.shape, *(1,) * (x.ndim - mask.ndim))
                       .expand(*index.shape, *x.shape[mask.ndim:])) for x in xs]
    return mask.gather(-1, index), gather, index
