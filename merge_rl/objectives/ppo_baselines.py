"""MAPPO and IPPO ablations on TorchRL's losses, with the same actor and data as POCA.

``MAPPOLoss`` (Yu et al. 2022) gets a centralised per-agent value (each agent's value attends over
all active agents' observations); ``IPPOLoss`` (de Witt et al. 2020) an independent one (own
observation only). Both keep TorchRL's clipped objective and value loss (with its
``value_norm`` hook); this module adds what the merge data needs, so the train loop treats all
algorithms alike (``loss.compute_targets(td)``, then ``loss(minibatch)``):

* Reward: by default the same group reward as POCA (mean of the active agents' rewards, shared
  by all), so the ablation changes only the critic; ``group_reward="none"`` uses each agent's
  own reward.
* Targets: per-slot TD(lambda) returns of each agent's value (the same ``gamma``/``lmbda`` as
  POCA). An agent that leaves the zone (``("agents","done")``) is handled by ``leavers``:

  - ``"group_value"`` (default; POCA's rule, Cohen et al. 2021): it bootstraps from the value of
    the state it left, the mean of the values of the agents still there;
  - ``"team_return"`` (Yu et al. 2022's code keeps a departed agent out of the loss while the team
    reward goes on until the episode ends): its last decision's target is its reward plus the
    team's discounted TD(lambda) return from there on (the group reward of the agents present,
    bootstrapped from the mean of their values);
  - ``"absorbing"``: a zero bootstrap, the absorbing state that posthumous credit replaces; under
    a negative team reward an agent then gains by leaving sooner, whatever it costs the others.

  Where the zone is empty no agent's value exists: the team return runs through the empty steps
  (lambda 1) and is cut with a zero bootstrap only at the batch's end. Zero bootstrap at root
  ``terminated`` (the env only truncates).
* Masking: reductions over ``loss_mask_key = ("agents","mask")``; advantages standardised over
  the decisions of the whole batch (active slots with >= 2 legal actions) in
  :meth:`compute_targets` and 0 elsewhere (TorchRL's own standardisation would include empty
  slots). With the actor's ``MaskedCategorical`` a single-action decision has ratio 1 and
  entropy 0, so it adds no gradient to the policy or entropy terms (it does dilute their mean).
  ``value_norm``: TorchRL's ``PopArtValueNorm``, its statistics updated once per batch on the
  active slots' targets (TorchRL's hook would count the padding). TorchRL's diagnostics
  (``clip_fraction``, ``kl_approx``, ...) are unmasked means.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.modules.value_norm import PopArtValueNorm
from torchrl.objectives.multiagent import IPPOLoss, MAPPOLoss

from merge_rl.config import AlgoConfig, Leavers, ModelConfig, _one_of
from merge_rl.models import DEFAULT_SIZES, ModelSizes, make_agent_value_network, on_slots
from merge_rl.objectives.poca import decision_mask, masked_standardize, next_step_values, reverse_scan, selected_mean
from merge_rl.objectives.registry import EnvDims, model_sizes, ppo_loss_kwargs, register

LEAVERS = tuple(m.value for m in Leavers)


def per_slot_returns(reward, team_reward, value_next, mask, next_mask, leaving, root_cut, discount, lmbda, leavers):
    """TD(lambda) targets ``[*B, T, N]`` of per-agent values (time = dim -2; module docstring).

    ``reward`` ``[*B, T, N]`` (what each slot's agent gets at ``t``), ``team_reward`` ``[*B, T]``
    (the group's reward, what a departed agent's return goes on with), ``value_next`` ``V_i(s_{t+1})``
    ``[*B, T, N]``, ``mask`` / ``next_mask`` the active slots at ``t`` / ``t+1``, ``leaving`` the
    slots whose agent left at ``t``, ``root_cut`` ``[*B, T]`` the episode's or batch's end,
    ``discount`` ``[*B, T]`` (``gamma``, 0 where the episode terminated). Returns the slots'
    targets ``G`` (0 in inactive slots).
    """
    present = next_mask.any(-1)
    team_value = torch.where(next_mask, value_next, 0).sum(-1) / next_mask.sum(-1).clamp_min(1)
    # the team's return T_t = team_reward_t + discount_t * team_boot_t, where the state the agents
    # move to is, as the team sees it, its agents' mean value u, or (zone empty) the team's return
    # T_{t+1} through the empty steps, 0 at the batch's end; team_boot_t = u where cut, else
    # (1 - lmbda) u + lmbda T_{t+1}: an affine recursion in T_{t+1}, one scan over time
    team_own = torch.where(present, torch.where(root_cut, team_value, (1 - lmbda) * team_value), 0)
    team_next = torch.where(root_cut, 0, torch.where(present, lmbda, 1.0))
    team = reverse_scan(team_reward + discount * team_own, discount * team_next)
    t_next = torch.cat([team[..., 1:], torch.zeros_like(team[..., :1])], -1)  # T_{t+1}
    u = torch.where(present, team_value, torch.where(root_cut, 0, t_next))
    team_boot = torch.where(root_cut, u, (1 - lmbda) * u + lmbda * t_next)
    leave = {"group_value": u, "team_return": team_boot, "absorbing": torch.zeros_like(u)}[leavers].unsqueeze(-1)
    # G_t = r_t + discount_t * (the leaver's bootstrap, else V'_t where cut, else (1 - lmbda) V'_t +
    # lmbda G_{t+1}), 0 where inactive: the terms without G_{t+1}, its factor, one scan over time
    cut, disc = root_cut.unsqueeze(-1), discount.unsqueeze(-1)
    boot = torch.where(leaving, leave, torch.where(cut, value_next, (1 - lmbda) * value_next))
    own = torch.where(mask, reward + disc * boot, 0)
    return reverse_scan(own, torch.where(mask & ~leaving & ~cut, disc * lmbda, 0), dim=-2)


class _MergeTargets:
    """Shared ``__init__`` defaults and :meth:`compute_targets` for the two TorchRL losses."""

    def __init__(
        self,
        actor,
        critic,
        *,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        group_reward: str = "mean",
        reward_scale: float = 1.0,
        normalize_advantage: bool = True,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 5e-3,
        critic_coeff: float = 0.5,
        clip_value: float | None = None,
        loss_critic_type: str = "l2",
        leavers: str = "group_value",
        value_norm: bool = False,
        **kwargs,
    ) -> None:
        if group_reward not in ("mean", "sum", "none", "own_plus_mean"):
            raise ValueError(f"group_reward must be 'mean', 'sum', 'own_plus_mean' or 'none', got {group_reward!r}")
        if leavers not in LEAVERS:
            raise ValueError(f"leavers must be one of {LEAVERS}, got {leavers!r}")
        super().__init__(
            actor,
            critic,
            clip_epsilon=clip_epsilon,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            clip_value=clip_value,
            loss_critic_type=loss_critic_type,
            normalize_advantage=False,
            log_explained_variance=False,
            value_norm=PopArtValueNorm(shape=1) if value_norm else None,
            **kwargs,
        )
        self.group_reward, self.standardize_advantage = group_reward, normalize_advantage
        self.reward_scale, self.leavers = float(reward_scale), leavers
        self.target_gamma, self.target_lmbda = float(gamma), float(lmbda)
        self.loss_mask_key = ("agents", "mask")
        self.set_keys(
            value=("agents", "state_value"),
            advantage=("agents", "advantage"),
            value_target=("agents", "value_target"),
        )

    def _values(self, td: TensorDictBase) -> torch.Tensor:
        """The critic's ``V_i`` ``[*B, T, N]`` on ``td`` with the current (detached) parameters."""
        params = self._cached_critic_network_params_detached
        with params.to_module(self.critic_network) if self.functional else contextlib.nullcontext():
            out = self.critic_network(td.select(*self.critic_network.in_keys))
        return out.get(self.tensor_keys.value).squeeze(-1)

    @torch.no_grad()
    def compute_targets(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Targets (time = last batch dim) from the env keys of the POCA data contract.

        Writes ``("agents","state_value"|"value_target"|"advantage")`` ``[*B, T, N, 1]``.
        """
        td, nxt = tensordict, tensordict.get("next")
        if td.batch_dims < 1:
            raise ValueError("compute_targets needs a time dimension (the last batch dim)")
        mask, next_mask = td.get(("agents", "mask")), nxt.get(("agents", "mask"))
        reward = torch.where(mask, nxt.get(("agents", "reward")).squeeze(-1), 0) * self.reward_scale
        group = reward.sum(-1, keepdim=True)
        if self.group_reward != "sum":
            group = group / mask.sum(-1, keepdim=True).clamp_min(1)
        if self.group_reward != "none":
            reward = group.expand_as(reward) + (reward if self.group_reward == "own_plus_mean" else 0)
        false = torch.zeros(td.shape, dtype=torch.bool, device=td.device)
        root = {k: nxt.get(k, default=false.unsqueeze(-1)).squeeze(-1) for k in ("done", "terminated", "truncated")}
        root_cut = root["done"] | root["truncated"]
        root_cut[..., -1] = True
        value = self._values(td)
        # V_i(s_{t+1}): the following step's V_i where its observation is td["next"]'s
        value_next = next_step_values(td, value, self.critic_network.in_keys, self._values)
        leaving = nxt.get(("agents", "done")).squeeze(-1) & mask
        returns = per_slot_returns(
            reward,
            group.squeeze(-1),
            value_next,
            mask,
            next_mask,
            leaving,
            root_cut,
            self.target_gamma * (~root["terminated"]).to(reward.dtype),
            self.target_lmbda,
            self.leavers,
        )
        if self.value_norm is not None and mask.any():
            self.value_norm.update(returns[mask].unsqueeze(-1))
        key, decisions = self.tensor_keys.advantage, decision_mask(td)
        advantage = torch.where(decisions, returns - value, 0).unsqueeze(-1)
        td.set(self.tensor_keys.value, value.unsqueeze(-1))
        td.set(self.tensor_keys.value_target, returns.unsqueeze(-1))
        td.set(key, masked_standardize(advantage, decisions) if self.standardize_advantage else advantage)
        return td

    def _critic_loss_inputs(self, target_return, state_value, old_state_value):
        """Normalised by ``value_norm``'s statistics, updated in :meth:`compute_targets` only."""
        if self.value_norm is None:
            return target_return, state_value, old_state_value
        norm = self.value_norm.normalize
        return (
            norm(target_return.detach()),
            norm(state_value),
            None if old_state_value is None else norm(old_state_value),
        )

    def _get_cur_log_prob(self, tensordict: TensorDictBase, params=None):
        """TorchRL's, with the actor on the decisions only (:func:`merge_rl.models.actor.on_slots`):
        every other active slot has one legal action, log-probability 0 and entropy 0 either way."""
        return super()._get_cur_log_prob(on_slots(self.actor_network, tensordict, decision_mask(tensordict)), params)

    def _log_weight(self, tensordict: TensorDictBase, adv_shape: torch.Size):
        out = super()._log_weight(tensordict, adv_shape)
        self._seen["dist"] = out[1]  # the policy of this forward, for the logged entropy
        return out

    def loss_critic(self, tensordict: TensorDictBase):
        out = super().loss_critic(tensordict)
        self._seen["value"] = tensordict.get(self.tensor_keys.value)  # the value net wrote it there
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """TorchRL's loss terms, plus ``approx_kl``, ``explained_variance`` (of the value w.r.t. its
        target over active slots) and ``entropy`` over the decisions as in :class:`POCALoss`;
        non-scalar ``ESS`` dropped. Computes the targets first if ``advantage`` is missing. The
        diagnostics read the policy and the values of TorchRL's own forward pass
        (:meth:`_log_weight`, :meth:`loss_critic`): no second pass of either net."""
        if tensordict.get(self.tensor_keys.advantage, None) is None:
            tensordict = self.compute_targets(tensordict.clone(False))
        self._seen = {}
        try:
            out = super().forward(tensordict)
            dist, value = self._seen["dist"], self._seen["value"]
        finally:
            self._seen = {}
        out.set("approx_kl", out.get("kl_approx"))
        out.exclude("ESS", inplace=True)
        with torch.no_grad():  # logged entropy over the decisions, as POCALoss logs it (TorchRL's averages every slot)
            out.set("entropy", selected_mean(dist.entropy(), decision_mask(tensordict)))
            m = tensordict.get(("agents", "mask"))
            target = tensordict.get(self.tensor_keys.value_target)[m]
            resid = target - value[m]
            ev = 1 - resid.var(correction=0) / (target.var(correction=0) + 1e-8)
        out.set("explained_variance", torch.nan_to_num(ev))  # 0 when no slot is active
        return out


class MergeMAPPOLoss(_MergeTargets, MAPPOLoss):
    """TorchRL ``MAPPOLoss`` with :meth:`compute_targets` for the merge data (module docstring)."""


class MergeIPPOLoss(_MergeTargets, IPPOLoss):
    """TorchRL ``IPPOLoss`` with :meth:`compute_targets` for the merge data (module docstring)."""


def make_ppo_loss(
    actor, sizes: ModelSizes = DEFAULT_SIZES, *, centralised: bool, **kwargs
) -> MergeMAPPOLoss | MergeIPPOLoss:
    """MAPPO (``centralised``: an attention value over every agent, :class:`MergeMAPPOLoss`) or IPPO
    (an independent, own-observation value, :class:`MergeIPPOLoss`) with a value net of ``sizes``;
    ``kwargs`` go to the loss."""
    critic = make_agent_value_network(sizes, centralised=centralised)
    return (MergeMAPPOLoss if centralised else MergeIPPOLoss)(actor, critic, **kwargs)


def make_mappo_loss(actor, *args, **kwargs) -> MergeMAPPOLoss:
    """MAPPO with a centralised attention value: :func:`make_ppo_loss`, ``centralised=True``."""
    return make_ppo_loss(actor, *args, centralised=True, **kwargs)


def make_ippo_loss(actor, *args, **kwargs) -> MergeIPPOLoss:
    """IPPO with an independent (own-observation) value: :func:`make_ppo_loss`, ``centralised=False``."""
    return make_ppo_loss(actor, *args, centralised=False, **kwargs)


@dataclass
class _PerAgentValueConfig(AlgoConfig):
    """What MAPPO and IPPO share: the shared PPO settings and the target of an agent that leaves."""

    leavers: Leavers = Leavers.group_value  # an agent leaving the zone: see merge_rl.objectives.ppo_baselines

    def validate(self, prefix: str = "algo") -> None:
        super().validate(prefix)
        _one_of(f"{prefix}.leavers", self.leavers, Leavers)


@dataclass
class MAPPOConfig(_PerAgentValueConfig):
    """MAPPO (``conf/algo/mappo.yaml``): the shared PPO settings, a centralised value per agent."""

    name: str = "mappo"


@dataclass
class IPPOConfig(_PerAgentValueConfig):
    """IPPO (``conf/algo/ippo.yaml``): the shared PPO settings, an independent value per agent."""

    name: str = "ippo"


def build_ppo_loss(
    actor: TensorDictModule, algo: MAPPOConfig | IPPOConfig, dims: EnvDims, model: ModelConfig, centralised: bool
):
    return make_ppo_loss(
        actor,
        model_sizes(dims, model),
        centralised=centralised,
        leavers=Leavers(algo.leavers).value,
        **ppo_loss_kwargs(algo),
    )


def build_mappo_loss(actor: TensorDictModule, algo: MAPPOConfig, dims: EnvDims, model: ModelConfig):
    return build_ppo_loss(actor, algo, dims, model, centralised=True)


def build_ippo_loss(actor: TensorDictModule, algo: IPPOConfig, dims: EnvDims, model: ModelConfig):
    return build_ppo_loss(actor, algo, dims, model, centralised=False)


register(MAPPOConfig, build_mappo_loss)
register(IPPOConfig, build_ippo_loss)
