"""SUMO behind a TorchRL EnvBase: the session, the slots, observation/reward and the env."""
from merge_rl.envs.merge_env import METRICS, MergeEnv, metrics_dict
from merge_rl.envs.sumo_session import SumoError, SumoSession

__all__ = ["METRICS", "MergeEnv", "metrics_dict", "SumoError", "SumoSession"]
