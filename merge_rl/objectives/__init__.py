"""Losses and the algorithm registry: MA-POCA (ours) and the MAPPO / IPPO ablations on TorchRL's
losses. Importing this package registers them (:mod:`merge_rl.objectives.registry`)."""

from merge_rl.objectives.poca import POCAConfig, POCALoss, masked_standardize
from merge_rl.objectives.ppo_baselines import (
    IPPOConfig,
    MAPPOConfig,
    MergeIPPOLoss,
    MergeMAPPOLoss,
    make_ippo_loss,
    make_mappo_loss,
)
from merge_rl.objectives.registry import (
    ALGORITHMS,
    Algorithm,
    EnvDims,
    algorithm,
    build_learner,
    env_dims,
    model_sizes,
    register,
)

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "EnvDims",
    "IPPOConfig",
    "MAPPOConfig",
    "MergeIPPOLoss",
    "MergeMAPPOLoss",
    "POCAConfig",
    "POCALoss",
    "algorithm",
    "build_learner",
    "env_dims",
    "make_ippo_loss",
    "make_mappo_loss",
    "masked_standardize",
    "model_sizes",
    "register",
]
