"""Attention models for merge-rl: shared entity attention, decentralised actor, MA-POCA critic,
the ablations' per-agent values."""

from merge_rl.models.actor import ACTOR_IN_KEYS, PolicyNet, SamplingPolicy, make_actor, on_slots, rollout_policy
from merge_rl.models.agent_value import AgentValueNet, make_agent_value_network
from merge_rl.models.attention import EntityAttention, ObservationEncoder, masked_set_mean, zero_inactive
from merge_rl.models.critic import CRITIC_IN_KEYS, POCACritic, make_critic, make_value_module
from merge_rl.models.sizes import DEFAULT_SIZES, ModelSizes

__all__ = [
    "ACTOR_IN_KEYS",
    "AgentValueNet",
    "CRITIC_IN_KEYS",
    "DEFAULT_SIZES",
    "EntityAttention",
    "ModelSizes",
    "ObservationEncoder",
    "POCACritic",
    "PolicyNet",
    "SamplingPolicy",
    "make_actor",
    "make_agent_value_network",
    "make_critic",
    "make_value_module",
    "masked_set_mean",
    "on_slots",
    "rollout_policy",
    "zero_inactive",
]
