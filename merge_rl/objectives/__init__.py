"""Losses: MA-POCA (ours) and the MAPPO / IPPO ablations built on TorchRL's losses."""
from merge_rl.objectives.poca import POCALoss, masked_standardize
from merge_rl.objectives.ppo_baselines import (
    AgentValueNet, MergeIPPOLoss, MergeMAPPOLoss, make_agent_value_network, make_ippo_loss,
    make_mappo_loss,
)

__all__ = [
    "AgentValueNet", "MergeIPPOLoss", "MergeMAPPOLoss", "POCALoss", "make_agent_value_network",
    "make_ippo_loss", "make_mappo_loss", "masked_standardize",
]
