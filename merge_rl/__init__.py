"""merge-rl: MA-POCA on TorchRL for autonomous vehicles merging on a highway, simulated in SUMO.

The Python API shares the Hydra config of the command line (``conf/``): every function takes
command-line style ``overrides`` such as ``["env.demand=high", "seed=3"]``.
"""

from __future__ import annotations

from merge_rl.config import Config, ConfigError

# The functions below import their wing when called, so that ``import merge_rl`` (configs, the
# notebooks' first cell, worker processes) does not pay for torch, TorchRL and matplotlib.

__all__ = ["Config", "ConfigError", "compose", "evaluate", "load_policy", "make_env", "train"]


def compose(overrides: list[str] | None = None, config_name: str = "config"):
    """The composed, validated config of ``conf/<config_name>.yaml`` with ``overrides``
    (see :func:`merge_rl.composition.compose`)."""
    from merge_rl.composition import compose as _compose

    return _compose(overrides, config_name)


def make_env(overrides: list[str] | None = None, **kwargs):
    """Build the merge env from ``conf/`` with command-line style ``overrides``.

    ``make_env()`` is the default scenario; ``make_env(["env.demand=high", "seed=3"])`` composes
    like the command line. Usable as ``ParallelEnv(2, merge_rl.make_env)``: SUMO starts lazily
    in each worker. Bad values raise :class:`ConfigError` naming the field, before SUMO starts.
    """
    from merge_rl.envs import MergeEnv

    cfg = compose(overrides)
    return MergeEnv(cfg.env, seed=cfg.seed, **kwargs)


def train(overrides: list[str] | None = None) -> dict:
    """Train as ``python -m merge_rl.train <overrides>``; returns ``{"run_dir", "final", "history"}``.

    Without ``run_dir=...`` the run goes to ``runs/<timestamp>`` under the current directory.
    """
    from merge_rl.composition import compose as _compose
    from merge_rl.training.loop import train as _train
    from merge_rl.training.resume import finished_config

    overrides = list(overrides or [])  # validated as merged with a resumed run's stored config
    return _train(finished_config(_compose(overrides, validate=False), overrides))


def load_policy(path, *, greedy: bool = True, which: str = "chosen"):
    """The trained actor of a checkpoint or run folder (see :func:`merge_rl.training.policy.load_policy`)."""
    from merge_rl.training.policy import load_policy as _load

    return _load(path, greedy=greedy, which=which)


def evaluate(overrides=None) -> list[dict]:
    """Score policies as ``python -m merge_rl.evaluate <overrides>``; returns the rows of results.csv."""
    from merge_rl.evaluation.evaluate import evaluate as _evaluate

    return _evaluate(overrides)
