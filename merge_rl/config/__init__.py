"""Typed configuration: one dataclass per component, registered in Hydra's ConfigStore.

Hydra type-checks overrides against these schemas (``env.max_agents=abc`` fails while composing);
the range checks in ``__post_init__`` run when :func:`to_config` turns the composed DictConfig into
dataclasses, i.e. once, before any SUMO or worker process starts. Every failure is a
:class:`ConfigError` whose one-line message names the field (``env.max_agents must be > 0, got -1``).

This module is the face: the top-level :class:`Config`, the schemas' registration and every name
of the package. The dataclasses live by component:

- :mod:`merge_rl.config.checks`: the field checks (``check``, ``finite``, ``positive``, ``one_of``, ``fraction``)
- :mod:`merge_rl.config.env`: the scenario (:class:`EnvConfig`, :class:`RewardConfig`, :class:`RoadConfig`)
- :mod:`merge_rl.config.road_check`: the road built from a :class:`RoadConfig` (netconvert, sumolib)
- :mod:`merge_rl.config.algo`: the learner (:class:`AlgoConfig`, :class:`ModelConfig`)
- :mod:`merge_rl.config.run`: a training run's collection and logging (:class:`CollectorConfig`, :class:`LoggerConfig`)
- :mod:`merge_rl.config.evaluation`: the evaluation (:class:`EvalConfig`, :class:`RuleConfig`, the policy defaults)

It imports only the project's leaves: its errors (:mod:`merge_rl.errors`), the bounds from the road
and the machine (:mod:`merge_rl.limits`), the road read from its network (:mod:`merge_rl.scenario.road`,
sumolib), the checks of user-supplied route files (:mod:`merge_rl.scenario.files`), the registered
observations (:mod:`merge_rl.observation_registry`) and action sets (:mod:`merge_rl.actions`, numpy);
nothing that imports torch, TorchRL or SUMO.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from merge_rl.config.algo import Advantage, AlgoConfig, CriticLoss, GroupReward, Leavers, LRSchedule, ModelConfig
from merge_rl.config.checks import (
    _check,
    _finite,
    _fraction,
    _one_of,
    _positive,
    check,
    finite,
    fraction,
    integer,
    one_of,
    positive,
)
from merge_rl.config.env import (
    _DEFAULT_ROAD,
    ActionSet,
    AvLaneChanges,
    Backend,
    CollisionAction,
    Control,
    EnvConfig,
    RewardConfig,
    RoadConfig,
    RoadMixConfig,
    sync_env_groups,
)
from merge_rl.config.evaluation import (
    PRETRAINED,
    TRAINED_POLICIES,
    CheckpointChoice,
    EvalConfig,
    RuleConfig,
    _rules,
    default_checkpoint,
    default_policies,
    policy_names,
)
from merge_rl.config.run import BestBy, CollectorBackend, CollectorConfig, LoggerBackend, LoggerConfig, WorkerFailure
from merge_rl.errors import ConfigError, TrainingError
from merge_rl.limits import check_training
from merge_rl.scenario.drivers import DriversConfig

__all__ = [
    "CONF_DIR",
    "PRETRAINED",
    "TRAINED_POLICIES",
    "ActionSet",
    "Advantage",
    "AlgoConfig",
    "AvLaneChanges",
    "Backend",
    "BestBy",
    "CheckpointChoice",
    "CollectorBackend",
    "CollectorConfig",
    "CollisionAction",
    "Config",
    "ConfigError",
    "Control",
    "CriticLoss",
    "DriversConfig",
    "EnvConfig",
    "EvalConfig",
    "GroupReward",
    "LRSchedule",
    "Leavers",
    "LoggerBackend",
    "LoggerConfig",
    "ModelConfig",
    "RewardConfig",
    "RoadConfig",
    "RoadMixConfig",
    "RuleConfig",
    "TrainingError",
    "WorkerFailure",
    "_DEFAULT_ROAD",
    "_check",
    "_finite",
    "_fraction",
    "_one_of",
    "_positive",
    "_rules",
    "check",
    "default_checkpoint",
    "default_policies",
    "finite",
    "fraction",
    "integer",
    "one_of",
    "policy_names",
    "positive",
    "register_configs",
    "sync_env_groups",
    "to_config",
]

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


@dataclass
class Config:
    """Top-level config of the apps (``python -m merge_rl.train``)."""

    seed: int = 0
    # the road group (road=lane_drop | lane_drop_3 | on_ramp | bottleneck, road.net_file=..., road.routes=...): the env's
    # road (env.road); None: env.road as given
    road: Optional[RoadConfig] = None
    # the drivers group (drivers=krauss | krauss_calibrated, drivers.params.accel=...): the env's human
    # drivers (env.drivers); None: env.drivers as given
    drivers: Optional[DriversConfig] = None
    env: EnvConfig = field(default_factory=EnvConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    run_dir: Optional[str] = None  # defaults to Hydra's run directory
    resume: Optional[str] = None  # run dir or checkpoint to continue from
    # run dir or checkpoint whose learned weights (actor, critic, baseline) start this run: fine-tuning, with
    # a fresh optimiser, schedule and counters (its chosen checkpoint; the model and env shapes must match)
    init: Optional[str] = None
    # torch intra-op threads while optimising; None: the CPUs this process may run on (at most
    # torch's own default: OMP_NUM_THREADS, which Ray sets per job) that no other process is running
    # on when the update starts (merge_rl.training.update.idle_cpus). The collector's workers wait while
    # the learner optimises, so their cores are free then (measured: the cooperative update 1.4x
    # faster with 2 threads than 1 on 2 cores; a thread on a CPU another process holds makes it
    # 13-18x slower). The float rounding of the update depends on it: 1 gives the same numbers on any machine
    learner_threads: Optional[int] = None

    def __post_init__(self) -> None:
        sync_env_groups(self)
        check(
            self.init is None or self.resume is None,
            "init",
            "must be null with resume (a resumed run continues from its own weights)",
            self.init,
        )
        check(
            self.learner_threads is None or (isinstance(self.learner_threads, int) and self.learner_threads > 0),
            "learner_threads",
            "must be null or an integer > 0",
            self.learner_threads,
        )
        check_training(self)  # batch vs minibatch vs run, and their memory on this machine


def register_configs() -> None:
    """Register the schemas so that yaml files can start from them (``defaults: [schema, ...]``)."""
    cs = ConfigStore.instance()
    cs.store(name="schema", node=Config)
    cs.store(name="evaluate_schema", node=EvalConfig)


def to_config(cfg: DictConfig | Config) -> Config:
    """Composed DictConfig -> validated :class:`Config` dataclasses (raises :class:`ConfigError`)."""
    if isinstance(cfg, Config):
        return cfg
    return OmegaConf.to_object(cfg)


register_configs()
