"""merge-rl: MA-POCA on TorchRL for autonomous vehicles merging on a highway, simulated in SUMO."""
from __future__ import annotations

from merge_rl.config import Config, ConfigError, compose

__all__ = ["Config", "ConfigError", "compose", "make_env"]


def make_env(overrides: list[str] | None = None, **kwargs):
    """Build the merge env from ``conf/`` with command-line style ``overrides``.

    ``make_env()`` is the default scenario; ``make_env(["env.demand=high", "seed=3"])`` composes
    like the command line. Usable as ``ParallelEnv(2, merge_rl.make_env)``: SUMO starts lazily
    in each worker. Bad values raise :class:`ConfigError` naming the field, before SUMO starts.
    """
    from merge_rl.envs import MergeEnv

    cfg = compose(overrides)
    return MergeEnv(cfg.env, seed=cfg.seed, **kwargs)
