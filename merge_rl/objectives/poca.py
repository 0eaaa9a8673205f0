"""MA-POCA loss (Cohen et al. 2021, "On the Use and Misuse of Absorbing States in Multi-agent
Reinforcement Learning", arXiv:2111.05992), as in ML-Agents' ``poca`` trainer.

* Reward of agent i at ``t``: the group reward (sum or mean of the active agents' rewards,
  shared by all) or, with ``group_reward="own_plus_mean"``, its own reward plus the mean (as
  ML-Agents, which adds every agent's own reward to the group reward); times ``reward_scale``
  so that returns stay O(1) (``1 - gamma`` turns a reward of ~1 per step into returns of ~1).
* Targets: per-slot TD(lambda) returns from the group value ``V`` (Cohen et al. 2021, Eq. 4-5).
  An agent that leaves early bootstraps from ``V(s_{t+1})`` of the group it left ("posthumous
  credit", Sec. 4), never across a slot reused by a new vehicle; zero bootstrap only at true
  (root) termination. The zone may empty and refill: ``V`` of an empty zone is a learned value
  (trained on the group's TD(lambda) return), never an absorbing zero.
* Advantage ``A_i = G_i - b_i(s, a_-i)`` with the counterfactual baseline (Eq. 6), standardised
  over the *decisions* of the batch: active slots with more than one legal action
  (``("agents","action_mask")``). A decision with one legal action (a merged AV) adds nothing
  to the policy loss or the entropy; its agent stays in the group for the critic and reward.
* Loss: PPO clipped surrogate + ``critic_coeff * (L_V + baseline_coeff * L_b)``
  ``- entropy_coeff * H``; ``V`` and ``b`` regress on the same ``G`` with optional value clipping,
  ``V`` over the active slots, ``b`` over the decisions: a baseline is only ever used as the
  reference of a decision's advantage, so the critic computes it only there (the legal actions
  are among its inputs) and an agent without a choice costs no counterfactual set.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.modules.value_norm import PopArtValueNorm
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss

from merge_rl.config import Advantage, AlgoConfig, ConfigError, GroupReward, ModelConfig, _one_of
from merge_rl.models.actor import ACTION_MASK_KEY, on_slots
from merge_rl.models.critic import POCACritic, make_critic, make_value_module
from merge_rl.objectives.registry import EnvDims, model_sizes, ppo_loss_kwargs, register

GROUP_REWARDS = ("mean", "sum", "own_plus_mean")
ADVANTAGES = ("counterfactual", "group_value")


def selected_mean(x: torch.Tensor, mask: torch.Tensor, dim: int | None = None) -> torch.Tensor:
    """Mean of the entries of ``x`` that ``mask`` selects (broadcast to ``x`` from the left), over
    all dims or over ``dim``; 0 where none is (a loss or a logged statistic; cf. the encoder's
    :func:`merge_rl.models.attention.masked_set_mean`, a set's mean feature vector). ``torch.where``, not ``x * mask``: garbage
    (NaN, inf) in masked-out entries stays out of the mean and its gradient."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)).expand_as(x)
    if dim is None:
        return torch.where(m, x, 0).sum() / m.sum().clamp_min(1)
    return torch.where(m, x, 0).sum(dim) / m.sum(dim).clamp_min(1)


def decision_mask(td: TensorDictBase, mask_key: NestedKey = ("agents", "mask")) -> torch.Tensor:
    """Active slots whose agent has a choice (>= 2 legal actions in ``("agents","action_mask")``).

    Without an action mask in ``td`` every active slot is a decision.
    """
    mask = td.get(mask_key)
    legal = td.get(ACTION_MASK_KEY, None)
    return mask if legal is None else mask & (legal.sum(-1) > 1)


def reverse_scan(a: torch.Tensor, c: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``x_t = a_t + c_t x_{t+1}`` backwards along ``dim`` (time), ``x`` past the end 0; ``a`` and
    ``c`` broadcast. Every TD(lambda) return here is this recursion once its per-step terms are
    known: one fused multiply-add per step on time-major copies, where the step-by-step form spends
    some ten small operations per step (a 1,024-step batch: ~20,000 of them)."""
    a, c = torch.broadcast_tensors(a, c)
    a_t, c_t = a.movedim(dim, 0).contiguous().unbind(0), c.movedim(dim, 0).contiguous().unbind(0)
    if not a_t:
        return a.clone()
    out = [a_t[-1]] * len(a_t)
    for t in reversed(range(len(a_t) - 1)):
        out[t] = torch.addcmul(a_t[t], c_t[t], out[t + 1])
    return torch.stack(out, 0).movedim(0, dim)


def group_returns(reward, next_value, cut, discount, lmbda):
    """TD(lambda) returns ``[*B, T]`` of a per-step reward ``[*B, T]`` (time = last dim).

    ``G_t = r_t + discount_t * ((1 - lmbda) V'_t + lmbda G_{t+1})``, with ``G_{t+1}`` replaced by
    ``V'_t`` where ``cut`` (end of episode or batch). Used for the value of an empty zone.
    """
    own = reward + discount * torch.where(cut, next_value, (1 - lmbda) * next_value)
    return reverse_scan(own, torch.where(cut, 0, discount * lmbda))


def next_step_values(td: TensorDictBase, value: torch.Tensor | None, keys, compute) -> torch.Tensor:
    """The values ``[*B, T, ...]`` of ``td["next"]``'s observations, given ``value``, the same
    network's values of ``td``'s own steps (``None``: none to reuse). A step whose next observation
    (every one of ``keys``, the network's inputs) is the following step's observation (as a
    collector writes them: every step but the batch's last and those before a reset) takes that
    step's value; ``compute(next_steps)`` (a flat tensordict of the others) gives the rest."""
    nxt = td.get("next").select(*keys)
    if value is None:
        return compute(nxt)
    reuse = torch.zeros(td.shape, dtype=torch.bool, device=td.device)
    if td.shape[-1] > 1:
        following, nexts = td.select(*keys)[..., 1:], nxt[..., :-1]
        same = torch.ones(following.shape, dtype=torch.bool, device=td.device)
        for key in keys:
            same &= (nexts.get(key) == following.get(key)).reshape(*same.shape, -1).all(-1)
        reuse[..., :-1] = same
    next_value = torch.zeros_like(value)
    next_value[..., :-1, :] = value[..., 1:, :]
    fresh = ~reuse
    if fresh.any():
        next_value[fresh] = compute(nxt[fresh])
    return next_value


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
        clip_value: value-clip radius around the old ``V``/``b`` (``None``: no clipping; the
            default, since targets are scaled to O(1) by ``reward_scale``).
        group_reward: ``"mean"`` or ``"sum"`` of the active agents' rewards, or
            ``"own_plus_mean"`` (each agent's own reward plus the mean).
        reward_scale: factor on every reward before the targets (e.g. ``1 - gamma``).
        normalize_advantage: standardise ``A`` over active slots in :meth:`compute_targets`.
        loss_critic_type: ``"l2"`` (MSE, as ML-Agents), ``"l1"`` or ``"smooth_l1"``.

    Masking: the value term is reduced over the active slots (``("agents","mask")``) and the
    empty steps; the baseline, policy and entropy terms over the decisions (:func:`decision_mask`).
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
        empty_value_target: NestedKey = "empty_value_target"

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
        clip_value: float | None = None,
        group_reward: str = "mean",
        reward_scale: float = 1.0,
        normalize_advantage: bool = True,
        loss_critic_type: str = "l2",
        value_norm: bool = False,
        advantage: str = "counterfactual",
    ) -> None:
        if group_reward not in GROUP_REWARDS:
            raise ValueError(f"group_reward must be one of {GROUP_REWARDS}, got {group_reward!r}")
        if advantage not in ADVANTAGES:
            raise ValueError(f"advantage must be one of {ADVANTAGES}, got {advantage!r}")
        super().__init__()
        #: "counterfactual": A_i = G_i - b_i(s, a_-i); "group_value": A_i = G_i - V(s) (the ablation
        #: without the counterfactual baseline: the same critic, targets and baseline regression)
        self.advantage = advantage
        #: TorchRL's PopArtValueNorm: V and b regress in units of the targets' running statistics
        self.value_norm = PopArtValueNorm(shape=1) if value_norm else None
        value_is_critics = value_network is None
        if value_network is None:
            if not isinstance(getattr(critic, "module", None), POCACritic):
                raise TypeError("pass value_network unless critic wraps a POCACritic")
            value_network = make_value_module(critic)
        #: ``V(s_{t+1})`` is the critic's own ``V`` of step ``t+1`` where that step's observation is
        #: ``td["next"]``'s: :meth:`compute_targets` then reuses it instead of recomputing it
        self.value_is_critics = value_is_critics
        self.actor_network, self.critic_network, self.value_network = actor, critic, value_network
        for name, value in dict(
            clip_epsilon=clip_epsilon,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            baseline_coeff=baseline_coeff,
            gamma=gamma,
            lmbda=lmbda,
            clip_value=clip_value,
        ).items():
            self.register_coeff_buffer(name, value)
        self.group_reward, self.normalize_advantage = group_reward, normalize_advantage
        self.reward_scale = float(reward_scale)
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
        return [
            *self.LOSS_TERMS,
            "entropy",
            "clip_fraction",
            "approx_kl",
            "explained_variance",
            "explained_variance_baseline",
            "loss_value",
            "loss_baseline",
        ]

    # ------------------------------------------------------------------ targets
    def _critic(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.critic_network(td.select(*self.critic_network.in_keys, strict=False))
        return out.get(self.tensor_keys.value), out.get(self.tensor_keys.baseline)

    #: steps per critic call in :meth:`compute_targets` (``None``: one call). The critic sorts the
    #: steps of a call by their number of agents and pads only within buckets of similar steps, so
    #: big calls cost no padding; the chunks only bound the memory of very large batches
    TARGET_CHUNK: int | None = 4096
    #: active agents per critic call in :meth:`compute_targets` (``None``: no limit; a step is
    #: never cut). Without gradients the critic's transients grow with the call's agent rows
    #: (its encoders' per-neighbour terms: about 14 kB per agent row at ``h`` = 64), so a batch of
    #: 2,048 steps of 253 agents in one call peaked at 7.6 GiB; at this many rows a call holds
    #: about 0.2 GiB. The default road's 2,048 x 2.9 agents stay one call.
    TARGET_CHUNK_AGENTS: int | None = 16384

    def _chunked(self, fn, td: TensorDictBase, keys) -> list[torch.Tensor]:
        """``fn(piece) -> (tensor [n, ...], ...)`` over ``td`` flattened and cut into pieces of
        at most :attr:`TARGET_CHUNK` steps and :attr:`TARGET_CHUNK_AGENTS` active agents (the
        ``mask``); each output reassembled to ``td``'s batch shape."""
        flat = td.select(*keys, strict=False).reshape(-1)
        steps = flat.shape[0]
        step = self.TARGET_CHUNK or max(steps, 1)
        mask = flat.get(self.tensor_keys.mask, None)
        if self.TARGET_CHUNK_AGENTS is None or mask is None or not steps:
            bounds = list(range(0, steps, step)) + [steps]
        else:  # greedy: each piece the most steps whose agents fit, at least one
            ends = mask.sum(-1).cumsum(0)
            bounds = [0]
            while bounds[-1] < steps:
                start = bounds[-1]
                before = int(ends[start - 1]) if start else 0
                fit = int(torch.searchsorted(ends, before + self.TARGET_CHUNK_AGENTS, right=True))
                bounds.append(min(steps, start + step, max(fit, start + 1)))
        parts = [fn(flat[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
        return [torch.cat(col).reshape(*td.shape, *col[0].shape[1:]) for col in zip(*parts)]

    def _next_value(self, td: TensorDictBase, value: torch.Tensor) -> torch.Tensor:
        """``V(s_{t+1})`` ``[*B, T, 1]`` of ``td["next"]`` (:func:`next_step_values`; with a value
        network of its own, every next step's from that network)."""
        value_key = self.value_network.out_keys[0]
        return next_step_values(
            td,
            value if self.value_is_critics else None,
            self.value_network.in_keys,
            lambda nxt: self._chunked(
                lambda t: (self.value_network(t).get(value_key),), nxt, self.value_network.in_keys
            )[0],
        )

    @torch.no_grad()
    def compute_targets(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``G``, ``A`` and the old ``V``/``b`` into ``tensordict`` (time = last batch dim).

        Reads ``mask`` ``[*B, T, N]``, ``("next", reward)`` ``[*B, T, N, 1]``,
        ``("next", done)`` ``[*B, T, N, 1]`` and the root ``("next", done|terminated|truncated)``
        ``[*B, T, 1]``. With ``r_t`` agent i's (scaled) reward, per slot ``i`` active at ``t``
        (Cohen et al. 2021, Eq. 4; ``V'`` is ``V(s_{t+1})`` from ``td["next"]``, the group i
        leaves behind, possibly empty)::

            G = r_t                                            if the episode terminated at t
            G = r_t + gamma * V'                               if i left, the episode was
                                                               truncated/done, or t = T-1
            G = r_t + gamma * ((1 - lmbda) V' + lmbda G_{t+1,i})  otherwise

        Writes ``value_target`` ``[*B, T, N, 1]`` (0 in inactive slots), ``advantage``
        ``= G - b`` (0 outside the decisions; standardised over them if
        ``normalize_advantage``), ``value`` ``[*B, T, 1]``, ``baseline`` ``[*B, T, N, 1]`` and
        root ``empty_value_target`` ``[*B, T, 1]``: the group's TD(lambda) return (reward 0 while
        the zone is empty), the target of ``V`` at the steps where no agent is active.
        """
        k, td = self.tensor_keys, tensordict
        if td.batch_dims < 1:
            raise ValueError("compute_targets needs a time dimension (the last batch dim)")
        value, baseline = self._chunked(self._critic, td, self.critic_network.in_keys)
        nxt = td.get("next")
        next_value = self._next_value(td, value).squeeze(-1)  # [*B, T]

        mask = td.get(k.mask)  # [*B, T, N]
        own = torch.where(mask, nxt.get(k.reward).squeeze(-1), 0) * self.reward_scale
        group = own.sum(-1)
        if self.group_reward != "sum":
            group = group / mask.sum(-1).clamp_min(1)
        reward = group.unsqueeze(-1).expand_as(own) + (own if self.group_reward == "own_plus_mean" else 0)  # [*B, T, N]
        false = torch.zeros_like(group, dtype=torch.bool)
        root_done = nxt.get(k.root_done, default=false.unsqueeze(-1)).squeeze(-1)
        root_trunc = nxt.get(k.root_truncated, default=false.unsqueeze(-1)).squeeze(-1)
        root_term = nxt.get(k.root_terminated, default=false.unsqueeze(-1)).squeeze(-1)
        root_cut = root_done | root_trunc
        root_cut[..., -1] = True
        cut = nxt.get(k.done).squeeze(-1) | root_cut.unsqueeze(-1)  # [*B, T, N]
        discount = self.gamma * (~root_term).to(group.dtype)  # [*B, T]

        # G_t = r_t + discount_t * (V'_t where cut, else (1 - lmbda) V'_t + lmbda G_{t+1}), 0 where
        # inactive: the terms without G_{t+1}, and G_{t+1}'s factor, then one scan over time
        v1, disc = next_value.unsqueeze(-1), discount.unsqueeze(-1)
        own = torch.where(mask, reward + disc * torch.where(cut, v1, (1 - self.lmbda) * v1), 0)
        returns = reverse_scan(own, torch.where(mask & ~cut, disc * self.lmbda, 0), dim=-2).unsqueeze(-1)
        empty_target = group_returns(group, next_value, root_cut, discount, self.lmbda).unsqueeze(-1)
        decisions = decision_mask(td, k.mask)
        reference = baseline if self.advantage == "counterfactual" else value.unsqueeze(-2).expand_as(baseline)
        advantage = torch.where(decisions.unsqueeze(-1), returns - reference, 0)
        if self.value_norm is not None and mask.any():
            self.value_norm.update(returns[mask])
        if self.normalize_advantage:
            advantage = masked_standardize(advantage, decisions)
        td.set(k.value_target, returns)
        td.set(k.empty_value_target, empty_target)
        td.set(k.advantage, advantage)
        td.set(k.value, value)
        td.set(k.baseline, baseline)
        return td

    # --------------------------------------------------------------------- loss
    def _critic_term(self, pred, old, target, mask) -> torch.Tensor:
        """Elementwise (optionally value-clipped) regression loss, ``[..., N, 1]``."""
        if self.value_norm is not None:
            norm = self.value_norm.normalize
            pred, old, target = norm(pred), norm(old), norm(target)
        loss = distance_loss(target, pred, loss_function=self.loss_critic_type)
        if self.clip_value is not None:
            clipped = old + (pred - old).clamp(-self.clip_value, self.clip_value)
            loss = torch.maximum(loss, distance_loss(target, clipped, loss_function=self.loss_critic_type))
        return torch.where(mask, loss, 0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Loss terms on a minibatch ``[*M]`` of time steps (all ``N`` slots each).

        Computes the targets first (treating the last batch dim as time) if ``advantage`` is
        missing. Returns ``loss_objective``, ``loss_critic``, ``loss_entropy`` (scalars with
        grad) and detached ``entropy`` (over decisions), ``clip_fraction``, ``approx_kl``,
        ``explained_variance`` (of ``V``, over active slots) and ``explained_variance_baseline`` (of
        ``b``, over decisions) w.r.t. ``G``, ``loss_value``, ``loss_baseline``. ``V`` regresses on every
        active ``G_i`` and, at steps with no active agent, on ``empty_value_target``.
        """
        k, td = self.tensor_keys, tensordict
        if td.get(k.advantage, None) is None:
            td = self.compute_targets(td.clone(False))
        mask = td.get(k.mask)
        decisions = decision_mask(td, k.mask)
        m = mask.unsqueeze(-1)  # [*M, N, 1]
        advantage = torch.where(decisions.unsqueeze(-1), td.get(k.advantage), 0)
        target = torch.where(m, td.get(k.value_target), 0)

        dist = self.actor_network.get_dist(on_slots(self.actor_network, td, decisions))  # the policy terms' slots
        log_prob = dist.log_prob(torch.where(mask, td.get(k.action), 0))
        log_ratio = torch.where(decisions, log_prob - td.get(k.sample_log_prob), 0).unsqueeze(-1)
        ratio = log_ratio.exp()
        eps = self.clip_epsilon
        surrogate = torch.minimum(ratio * advantage, ratio.clamp(1 - eps, 1 + eps) * advantage)
        entropy = selected_mean(dist.entropy(), decisions)

        value, baseline = self._critic(td)
        old_v = td.get(k.value)
        value_slots = value.unsqueeze(-2).expand_as(target)  # V(s_t) regresses on every active G_i
        per_slot = self._critic_term(value_slots, old_v.unsqueeze(-2).expand_as(target), target, m)
        empty = ~mask.any(-1, keepdim=True)  # [*M, 1]
        empty_target = td.get(k.empty_value_target)
        per_empty = self._critic_term(value, old_v, empty_target, empty)
        n_value = m.sum() + empty.sum()
        loss_value = (per_slot.sum() + per_empty.sum()) / n_value.clamp_min(1)
        d = decisions.unsqueeze(-1)
        loss_baseline = selected_mean(self._critic_term(baseline, td.get(k.baseline), target, d), d)

        with torch.no_grad():
            clip_fraction = selected_mean(((ratio - 1).abs() > eps).to(ratio.dtype), decisions)
            approx_kl = selected_mean((ratio - 1) - log_ratio, decisions)  # Schulman's k3 estimator
            explained_variance = explained_var(value_slots, target, m)
            explained_variance_baseline = explained_var(baseline, target, d)
        return TensorDict(
            {
                "loss_objective": -selected_mean(surrogate, decisions),
                "loss_critic": self.critic_coeff * (loss_value + self.baseline_coeff * loss_baseline),
                "loss_entropy": -self.entropy_coeff * entropy,
                "entropy": entropy.detach(),
                "clip_fraction": clip_fraction,
                "approx_kl": approx_kl,
                "explained_variance": explained_variance,
                "explained_variance_baseline": explained_variance_baseline,
                "loss_value": loss_value.detach(),
                "loss_baseline": loss_baseline.detach(),
            },
            batch_size=[],
        )


def explained_var(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``1 - Var(target - pred) / Var(target)`` over ``mask``; 0 when nothing is masked in."""
    m = mask.expand_as(target)
    t, resid = target[m], target[m] - pred[m]
    if t.numel() == 0:
        return torch.zeros((), dtype=target.dtype)
    return torch.nan_to_num(1 - resid.var(correction=0) / (t.var(correction=0) + 1e-8))


@dataclass
class POCAConfig(AlgoConfig):
    """MA-POCA (``conf/algo/poca.yaml``): the shared PPO settings plus the baseline's weight."""

    name: str = "poca"
    baseline_coeff: float = 0.5  # weight of the counterfactual baseline's regression in the critic loss
    # the advantage's reference: the counterfactual baseline b_i(s, a_-i) (MA-POCA) or the group value
    # V(s) (the ablation without the baseline: the same critic, targets and baseline regression)
    advantage: Advantage = Advantage.counterfactual
    # the counterfactual sets recomputed in the backward instead of saved (torch.utils.checkpoint;
    # the same loss and gradients): 24% less peak memory at 256 slots (5.35 -> 4.05 GiB) for 1.27x
    # the update's CPU time on the default road (docs/throughput.md), so off unless a config does
    # not fit otherwise (merge_rl.limits counts it)
    checkpoint_counterfactual: bool = False

    def validate(self, prefix: str = "algo") -> None:
        super().validate(prefix)
        _one_of(f"{prefix}.advantage", self.advantage, Advantage)
        if not isinstance(self.checkpoint_counterfactual, bool):
            raise ConfigError(
                f"{prefix}.checkpoint_counterfactual must be true or false, got {self.checkpoint_counterfactual!r}"
            )
        if GroupReward(self.group_reward) == GroupReward.none:
            raise ConfigError(
                f"{prefix}.group_reward=none is for algo=mappo / algo=ippo: POCA's group value needs a group "
                f"reward ({', '.join(GROUP_REWARDS)}), got 'none'"
            )
        if not isinstance(self.baseline_coeff, (int, float)) or not torch.isfinite(
            torch.tensor(float(self.baseline_coeff))
        ):
            raise ConfigError(f"{prefix}.baseline_coeff must be a finite number, got {self.baseline_coeff!r}")


def build_poca_loss(actor: TensorDictModule, algo: POCAConfig, dims: EnvDims, model: ModelConfig) -> POCALoss:
    """POCA's loss: a fresh attention critic (V and the counterfactual baseline) around ``actor``."""
    critic = make_critic(model_sizes(dims, model))
    critic.module.checkpoint_sets = bool(algo.checkpoint_counterfactual)
    return POCALoss(
        actor,
        critic,
        baseline_coeff=algo.baseline_coeff,
        advantage=Advantage(algo.advantage).value,
        **ppo_loss_kwargs(algo),
    )


register(POCAConfig, build_poca_loss)
