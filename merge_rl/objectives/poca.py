"""MA-POCA loss (Cohen et al. 2021, "On the Use and Misuse of Absorbing States in Multi-agent
Reinforcement Learning", arXiv:2111.05992), as in ML-Agents' ``poca`` trainer.

* Group reward ``r_t``: sum (or mean) of the active agents' rewards at ``t``, shared by all.
* Targets: per-slot TD(lambda) returns from the group value ``V`` (Cohen et al. 2021, Eq. 4-5).
  An agent that leaves early bootstraps from ``V(s_{t+1})`` of the group it left ("posthumous
  credit", Sec. 4), never across a slot reused by a new vehicle; zero bootstrap only at true
  (root) termination.
* Advantage ``A_i = G_i - b_i(s, a_-i)`` with the counterfactual baseline (Eq. 6), standardised
  over the active slots of the whole batch.
* Loss: PPO clipped surrogate + ``critic_coeff * (L_V + baseline_coeff * L_b)``
  ``- entropy_coeff * H``; ``V`` and ``b`` regress on the same ``G`` with optional value clipping.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss

from merge_rl.models.critic import POCACritic, make_value_module


def masked_standardize(x: torch.Tensor, mask: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(x - mean) / (std + eps)`` over entries where ``mask`` (broadcast to ``x``) is True.

    Population std (``correction=0``); masked entries are returned as 0.
    """
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)).expand_as(x)
    count = m.sum().clamp_min(1)
    mean = torch.where(m, x, 0).sum() / count
    std = (torch.where(m, x - mean, 0).pow(2).sum() / count).sqrt()
    return torch.where(m, (x - mean) / (std + eps), 0)


class POCALoss(LossModule):
    """MA-POCA: PPO with a group value ``V`` and counterfactual baselines ``b_i``.

    Args:
        actor: ``ProbabilisticActor`` from :func:`merge_rl.models.make_actor`.
        critic: ``TensorDictModule`` from :func:`merge_rl.models.make_critic`, writing
            ``"state_value"`` ``[*B, 1]`` and ``("agents","baseline")`` ``[*B, N, 1]``.
        value_network: module writing ``"state_value"`` without reading actions, applied to
            ``td["next"]``; defaults to :func:`make_value_module` on ``critic`` (shared weights).

    Keyword Args:
        clip_epsilon: PPO ratio clip. gamma, lmbda: discount and TD(lambda) in [0, 1].
        entropy_coeff, critic_coeff, baseline_coeff: weights (see module docstring).
        clip_value: value-clip radius around the old ``V``/``b`` (``None``: no clipping).
        group_reward: ``"mean"`` or ``"sum"`` of the active agents' rewards.
        normalize_advantage: standardise ``A`` over active slots in :meth:`compute_targets`.
        loss_critic_type: ``"l2"`` (MSE, as ML-Agents), ``"l1"`` or ``"smooth_l1"``.

    Masking: per-slot terms are reduced over ``loss_mask_key`` (default ``("agents","mask")``).
    ``loss_value``/``loss_baseline`` in the output are detached diagnostics already inside
    ``loss_critic``: summing every ``loss_*`` entry gives the right gradient, but log the total
    as the sum of :attr:`LOSS_TERMS`.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read and written; ``reward``/``done`` and the ``root_*`` keys live under ``"next"``."""

        action: NestedKey = ("agents", "action")
        sample_log_prob: NestedKey = ("agents", "action_log_prob")
        mask: NestedKey = ("agents", "mask")
        reward: NestedKey = ("agents", "reward")
        done: NestedKey = ("agents", "done")
        root_done: NestedKey = "done"
        root_terminated: NestedKey = "terminated"
        root_truncated: NestedKey = "truncated"
        value: NestedKey = "state_value"
        baseline: NestedKey = ("agents", "baseline")
        value_target: NestedKey = ("agents", "value_target")
        advantage: NestedKey = ("agents", "advantage")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    _loss_mask_key = ("agents", "mask")
    _schedulable_buffers = frozenset({"clip_epsilon", "entropy_coeff", "critic_coeff", "clip_value"})
    LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy")

    def __init__(
        self,
        actor: TensorDictModule,
        critic: TensorDictModule,
        value_network: TensorDictModule | None = None,
        *,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 5e-3,
        critic_coeff: float = 0.5,
        baseline_coeff: float = 0.5,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        clip_value: float | None = 0.2,
        group_reward: str = "mean",
        normalize_advantage: bool = True,
        loss_critic_type: str = "l2",
    ) -> None:
        if group_reward not in ("mean", "sum"):
            raise ValueError(f"group_reward must be 'mean' or 'sum', got {group_reward!r}")
        super().__init__()
        if value_network is None:
            if not isinstance(getattr(critic, "module", None), POCACritic):
                raise TypeError("pass value_network unless critic wraps a POCACritic")
            value_network = make_value_module(critic)
        self.actor_network, self.critic_network, self.value_network = actor, critic, value_network
        for name, value in dict(
            clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
            baseline_coeff=baseline_coeff, gamma=gamma, lmbda=lmbda, clip_value=clip_value,
        ).items():
            self.register_coeff_buffer(name, value)
        self.group_reward, self.normalize_advantage = group_reward, normalize_advantage
        self.loss_critic_type, self.reduction = loss_critic_type, "mean"

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self):
        k = self.tensor_keys
        keys = {*self.actor_network.in_keys, *self.critic_network.in_keys, k.action, k.sample_log_prob}
        keys |= {("next", key) for key in (*self.value_network.in_keys, k.reward, k.done)}
        keys |= {("next", k.root_done), ("next", k.root_terminated), ("next", k.root_truncated)}
        return sorted(keys, key=str)

    @property
    def out_keys(self):
        return [*self.LOSS_TERMS, "entropy", "clip_fraction", "approx_kl", "explained_variance",
                "loss_value", "loss_baseline"]

    # ------------------------------------------------------------------ targets
    def _critic(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.critic_network(td.select(*self.critic_network.in_keys, strict=False))
        return out.get(self.tensor_keys.value), out.get(self.tensor_keys.baseline)

    @torch.no_grad()
    def compute_targets(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``G``, ``A`` and the old ``V``/``b`` into ``tensordict`` (time = last batch dim).

        Reads ``mask`` ``[*B, T, N]``, ``("next", reward)`` ``[*B, T, N, 1]``,
        ``("next", done)`` ``[*B, T, N, 1]`` and the root ``("next", done|terminated|truncated)``
        ``[*B, T, 1]``. Per slot ``i`` active at ``t`` (Cohen et al. 2021, Eq. 4; ``V'`` is
        ``V(s_{t+1})`` from ``td["next"]``)::

            G = r_t                                            if the episode terminated at t
            G = r_t + gamma * V'                               if i left, the episode was
                                                               truncated/done, or t = T-1
            G = r_t + gamma * ((1 - lmbda) V' + lmbda G_{t+1,i})  otherwise

        Writes ``value_target`` ``[*B, T, N, 1]`` (0 in inactive slots), ``advantage``
        ``= G - b`` (standardised over active slots if ``normalize_advantage``), ``value``
        ``[*B, T, 1]`` and ``baseline`` ``[*B, T, N, 1]``. Returns ``tensordict``.
        """
        k, td = self.tensor_keys, tensordict
        if td.batch_dims < 1:
            raise ValueError("compute_targets needs a time dimension (the last batch dim)")
        value, baseline = self._critic(td)
        nxt = td.get("next")
        next_value = self.value_network(nxt.select(*self.value_network.in_keys, strict=False))
        next_value = next_value.get(self.value_network.out_keys[0]).squeeze(-1)  # [*B, T]

        mask = td.get(k.mask)  # [*B, T, N]
        reward = torch.where(mask, nxt.get(k.reward).squeeze(-1), 0)
        group = reward.sum(-1)
        if self.group_reward == "mean":
            group = group / mask.sum(-1).clamp_min(1)
        false = torch.zeros_like(group, dtype=torch.bool)
        root_done = nxt.get(k.root_done, default=false.unsqueeze(-1)).squeeze(-1)
        root_trunc = nxt.get(k.root_truncated, default=false.unsqueeze(-1)).squeeze(-1)
        root_term = nxt.get(k.root_terminated, default=false.unsqueeze(-1)).squeeze(-1)
        cut = nxt.get(k.done).squeeze(-1) | (root_done | root_trunc).unsqueeze(-1)  # [*B, T, N]
        cut[..., -1, :] = True
        discount = self.gamma * (~root_term).to(group.dtype)  # [*B, T]

        returns = torch.zeros_like(reward)
        g_next = torch.zeros_like(reward[..., 0, :])
        for t in reversed(range(td.shape[-1])):
            v1 = next_value[..., t, None]
            boot = torch.where(cut[..., t, :], v1, (1 - self.lmbda) * v1 + self.lmbda * g_next)
            g_next = torch.where(mask[..., t, :], group[..., t, None] + discount[..., t, None] * boot, 0)
            returns[..., t, :] = g_next
        returns = returns.unsqueeze(-1)
        advantage = torch.where(mask.unsqueeze(-1), returns - baseline, 0)
        if self.normalize_advantage:
            advantage = masked_standardize(advantage, mask)
        td.set(k.value_target, returns)
        td.set(k.advantage, advantage)
        td.set(k.value, value)
        td.set(k.baseline, baseline)
        return td

    # --------------------------------------------------------------------- loss
    def _critic_term(self, pred, old, target, mask) -> torch.Tensor:
        """Elementwise (optionally value-clipped) regression loss, ``[..., N, 1]``."""
        loss = distance_loss(target, pred, loss_function=self.loss_critic_type)
        if self.clip_value is not None:
            clipped = old + (pred - old).clamp(-self.clip_value, self.clip_value)
            loss = torch.maximum(loss, distance_loss(target, clipped, loss_function=self.loss_critic_type))
        return torch.where(mask, loss, 0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Loss terms on a minibatch ``[*M]`` of time steps (all ``N`` slots each).

        Computes the targets first (treating the last batch dim as time) if ``advantage`` is
        missing. Returns ``loss_objective``, ``loss_critic``, ``loss_entropy`` (scalars with
        grad) and detached ``entropy``, ``clip_fraction``, ``approx_kl``,
        ``explained_variance`` (of ``V`` w.r.t. ``G`` over active slots), ``loss_value``,
        ``loss_baseline``.
        """
        k, td = self.tensor_keys, tensordict
        if td.get(k.advantage, None) is None:
            td = self.compute_targets(td.clone(False))
        mask = td.get(k.mask)
        m = mask.unsqueeze(-1)  # [*M, N, 1]
        mean = lambda x: self._reduce_loss(x, td)  # noqa: E731  masked mean over active slots
        advantage = torch.where(m, td.get(k.advantage), 0)
        target = torch.where(m, td.get(k.value_target), 0)

        dist = self.actor_network.get_dist(td)
        log_prob = dist.log_prob(torch.where(mask, td.get(k.action), 0))
        log_ratio = torch.where(mask, log_prob - td.get(k.sample_log_prob), 0).unsqueeze(-1)
        ratio = log_ratio.exp()
        eps = self.clip_epsilon
        surrogate = torch.minimum(ratio * advantage, ratio.clamp(1 - eps, 1 + eps) * advantage)
        entropy = mean(dist.entropy().unsqueeze(-1))

        value, baseline = self._critic(td)
        value = value.unsqueeze(-2).expand_as(target)  # V(s_t) regresses on every active G_i
        old_value = td.get(k.value).unsqueeze(-2).expand_as(target)
        loss_value = mean(self._critic_term(value, old_value, target, m))
        loss_baseline = mean(self._critic_term(baseline, td.get(k.baseline), target, m))

        with torch.no_grad():
            clip_fraction = mean(((ratio - 1).abs() > eps).to(ratio.dtype))
            approx_kl = mean((ratio - 1) - log_ratio)  # Schulman's k3 estimator
            resid = target[m.expand_as(target)] - value[m.expand_as(target)]
            explained_variance = torch.nan_to_num(  # 0 when no slot is active
                1 - resid.var(correction=0) / (target[m.expand_as(target)].var(correction=0) + 1e-8)
            )
        return TensorDict(
            {
                "loss_objective": -mean(surrogate),
                "loss_critic": self.critic_coeff * (loss_value + self.baseline_coeff * loss_baseline),
                "loss_entropy": -self.entropy_coeff * entropy,
                "entropy": entropy.detach(),
                "clip_fraction": clip_fraction,
                "approx_kl": approx_kl,
                "explained_variance": explained_variance,
                "loss_value": loss_value.detach(),
                "loss_baseline": loss_baseline.detach(),
            },
            batch_size=[],
        )
