"""SUMO behind a TorchRL EnvBase: the session, the slots, observation/reward and the env.

The env's names load on first use, so that the pure pieces (``merge_rl.envs.observation``,
``reward``, ``slots``, ``delay``) import without torch, TorchRL or SUMO.
"""

_LAZY = {
    "METRICS": "merge_env",
    "MergeEnv": "merge_env",
    "metrics_dict": "merge_env",
    "metric_names": "merge_env",
    "SumoError": "sumo_session",
    "SumoSession": "sumo_session",
}

__all__ = ["METRICS", "MergeEnv", "metric_names", "metrics_dict", "SumoError", "SumoSession"]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"merge_rl.envs.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'merge_rl.envs' has no attribute {name!r}")
