"""MAPPO and IPPO ablations on TorchRL's losses, with the same actor and data as POCA.

``MAPPOLoss`` (Yu et al. 2022) gets a centralised per-agent value (each agent's value attends over
all active agents' observations); ``IPPOLoss`` (de Witt et al. 2020) an independent one (own
observation only). Both keep TorchRL's clipped objective and ``MultiAgentGAE``; this module adds
what the merge data needs, so the train loop treats all algorithms alike
(``loss.compute_targets(td)``, then ``loss(minibatch)``):

* Reward: by default the same group reward as POCA (mean of the active agents' rewards, shared
  by all), so the ablation changes only the critic and the credit of leavers;
  ``group_reward="none"`` uses each agent's own reward.
* Dones: an agent's trajectory ends when it leaves (``("agents","done")``) or the episode ends
  (root ``done``); its bootstrap is zero at ``("agents","terminated")`` or root ``terminated``,
  the absorbing-state treatment that MA-POCA's posthumous credit replaces (Cohen et al. 2021).
* Masking: reductions over ``loss_mask_key = ("agents","mask")``; advantages standardised over
  the decisions of the whole batch (active slots with >= 2 legal actions) in
  :meth:`compute_targets` and 0 elsewhere (TorchRL's own standardisation would include empty
  slots). With the actor's ``MaskedCategorical`` a single-action decision has ratio 1 and
  entropy 0, so it adds no gradient to the policy or entropy terms (it does dilute their mean). TorchRL's diagnostics (``clip_fraction``, ``kl_approx``, ...) are
  unmasked means.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives.multiagent import IPPOLoss, MAPPOLoss
from torchrl.objectives.utils import ValueEstimators

from merge_rl.config import AlgoConfig, ModelConfig
from merge_rl.models import make_agent_value_network
from merge_rl.objectives.poca import decision_mask, masked_mean, masked_standardize
from merge_rl.objectives.registry import EnvDims, ppo_loss_kwargs, register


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
        **kwargs,
    ) -> None:
        if group_reward not in ("mean", "sum", "none", "own_plus_mean"):
            raise ValueError(f"group_reward must be 'mean', 'sum', 'own_plus_mean' or 'none', got {group_reward!r}")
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
            **kwargs,
        )
        self.group_reward, self.standardize_advantage = group_reward, normalize_advantage
        self.reward_scale = float(reward_scale)
        self.loss_mask_key = ("agents", "mask")
        self.set_keys(
            value=("agents", "state_value"),
            advantage=("agents", "advantage"),
            value_target=("agents", "value_target"),
            reward=("agents", "gae_reward"),
            done=("agents", "gae_done"),
            terminated=("agents", "gae_terminated"),
        )
        # deactivate_vmap: TorchRL then calls the value net on the steps and their next steps one after
        # the other instead of under vmap, so it can skip the padding slots (AgentValueNet)
        self.make_value_estimator(ValueEstimators.MAGAE, gamma=gamma, lmbda=lmbda, deactivate_vmap=True)

    @torch.no_grad()
    def compute_targets(self, tensordict: TensorDictBase) -> TensorDictBase:
        """GAE targets (time = last batch dim) from the env keys of the POCA data contract.

        Writes ``("next","agents","gae_reward"|"gae_done"|"gae_terminated")`` ``[*B, T, N, 1]``,
        then ``("agents","state_value"|"value_target"|"advantage")`` ``[*B, T, N, 1]``.
        """
        td, nxt = tensordict, tensordict.get("next")
        mask = td.get(("agents", "mask"))
        reward = torch.where(mask.unsqueeze(-1), nxt.get(("agents", "reward")), 0) * self.reward_scale
        if self.group_reward != "none":
            group = reward.sum(-2, keepdim=True)
            if self.group_reward != "sum":
                group = group / mask.sum(-1)[..., None, None].clamp_min(1)
            reward = group.expand_as(reward) + (reward if self.group_reward == "own_plus_mean" else 0)
        false = torch.zeros_like(reward[..., 0, :], dtype=torch.bool)
        root = {key: nxt.get(key, default=false).unsqueeze(-2) for key in ("done", "terminated")}
        nxt.set(("agents", "gae_reward"), reward)
        nxt.set(("agents", "gae_done"), nxt.get(("agents", "done")) | root["done"])
        nxt.set(("agents", "gae_terminated"), nxt.get(("agents", "terminated")) | root["terminated"])
        self.value_estimator(
            td,
            params=self._cached_critic_network_params_detached,
            target_params=self.target_critic_network_params,
        )
        key, decisions = self.tensor_keys.advantage, decision_mask(td)
        advantage = torch.where(decisions.unsqueeze(-1), td.get(key), 0)
        td.set(key, masked_standardize(advantage, decisions) if self.standardize_advantage else advantage)
        return td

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
        non-scalar ``ESS`` dropped. The diagnostics read the policy and the values of TorchRL's own
        forward pass (:meth:`_log_weight`, :meth:`loss_critic`): no second pass of either net."""
        self._seen = {}
        try:
            out = super().forward(tensordict)
            dist, value = self._seen["dist"], self._seen["value"]
        finally:
            self._seen = {}
        out.set("approx_kl", out.get("kl_approx"))
        out.exclude("ESS", inplace=True)
        with torch.no_grad():  # logged entropy over the decisions, as POCALoss logs it (TorchRL's averages every slot)
            out.set("entropy", masked_mean(dist.entropy(), decision_mask(tensordict)))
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


def make_mappo_loss(
    actor,
    ego_dim: int = 3,
    neighbour_dim: int = 4,
    hidden: int = 128,
    heads: int = 4,
    neighbour_hidden: int | None = None,
    **kwargs,
) -> MergeMAPPOLoss:
    """MAPPO with a centralised attention value; ``kwargs`` go to :class:`MergeMAPPOLoss`."""
    critic = make_agent_value_network(
        ego_dim, neighbour_dim, hidden, heads, centralised=True, neighbour_hidden=neighbour_hidden
    )
    return MergeMAPPOLoss(actor, critic, **kwargs)


def make_ippo_loss(
    actor,
    ego_dim: int = 3,
    neighbour_dim: int = 4,
    hidden: int = 128,
    heads: int = 4,
    neighbour_hidden: int | None = None,
    **kwargs,
) -> MergeIPPOLoss:
    """IPPO with an independent (own-observation) value; ``kwargs`` go to :class:`MergeIPPOLoss`."""
    critic = make_agent_value_network(
        ego_dim, neighbour_dim, hidden, heads, centralised=False, neighbour_hidden=neighbour_hidden
    )
    return MergeIPPOLoss(actor, critic, **kwargs)


@dataclass
class MAPPOConfig(AlgoConfig):
    """MAPPO (``conf/algo/mappo.yaml``): the shared PPO settings, a centralised value per agent."""

    name: str = "mappo"


@dataclass
class IPPOConfig(AlgoConfig):
    """IPPO (``conf/algo/ippo.yaml``): the shared PPO settings, an independent value per agent."""

    name: str = "ippo"


def build_mappo_loss(actor: TensorDictModule, algo: MAPPOConfig, dims: EnvDims, model: ModelConfig):
    return make_mappo_loss(
        actor,
        dims.ego_dim,
        dims.neighbour_dim,
        model.hidden,
        model.heads,
        model.neighbour_hidden,
        **ppo_loss_kwargs(algo),
    )


def build_ippo_loss(actor: TensorDictModule, algo: IPPOConfig, dims: EnvDims, model: ModelConfig):
    return make_ippo_loss(
        actor,
        dims.ego_dim,
        dims.neighbour_dim,
        model.hidden,
        model.heads,
        model.neighbour_hidden,
        **ppo_loss_kwargs(algo),
    )


register(MAPPOConfig, build_mappo_loss)
register(IPPOConfig, build_ippo_loss)
