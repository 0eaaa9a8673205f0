"""A training run's collection (:class:`CollectorConfig`: where the simulations run) and logging
(:class:`LoggerConfig`: checkpoints, held-out evaluations, probes)."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from enum import Enum
from typing import Optional

from merge_rl.config.checks import check, fraction, integer, one_of, positive
from merge_rl.errors import ConfigError
from merge_rl.limits import check_collector


class CollectorBackend(str, Enum):
    local = "local"  # worker processes on this machine
    ray = "ray"  # Ray remote collectors


class WorkerFailure(str, Enum):
    stop = "stop"  # stop training with the last checkpoint
    restart = "restart"  # replace the collector (up to collector.max_restarts)


class LoggerBackend(str, Enum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"  # offline


class BestBy(str, Enum):
    """What ranks a run's checkpoints for ``best`` (``resolve_checkpoint``, ``evaluate``'s default)."""

    episode_reward = "episode_reward"  # the team return of training's latest finished episodes
    # the team return on logger.eval_seeds, scored at every checkpoint: the same traffic for every
    # checkpoint, where training's episodes differ in demand by more than policies do
    validation = "validation"


@dataclass
class CollectorConfig:
    """Where the SUMO simulations run (``conf/collector/{local,ray}.yaml``; one simulation per process).

    ``local``: ``workers`` processes on this machine (TorchRL's ``MultiSyncCollector``; 1 collects in
    the main process). ``ray``: ``workers`` remote collectors of TorchRL's ``RayCollector``, each
    holding one SUMO, on a Ray cluster started here (``ray_num_cpus``) or joined (``address``).
    A worker that dies stops training with the last checkpoint (``on_worker_failure=stop``) or is
    replaced by a fresh collector up to ``max_restarts`` times (``restart``).
    """

    backend: CollectorBackend = CollectorBackend.local
    workers: int = 2  # SUMO processes: local worker processes, or Ray remote collectors
    frames_per_batch: int = 2048  # env steps per iteration, over all workers
    # env steps of the whole run: the default scenario's main command (`make train`) is decisive within it
    # on 3 of 3 seeds (P(merge) >= 0.9 on held-out keep-lane probes; docs/throughput.md#time-to-quality)
    total_frames: int = 61_440
    on_worker_failure: WorkerFailure = WorkerFailure.stop
    max_restarts: int = 3  # restarts allowed over the whole run with on_worker_failure=restart
    cpus_per_worker: float = 1.0  # ray: CPUs reserved per remote collector
    ray_num_cpus: Optional[int] = None  # ray: CPUs of the local cluster started here (None: all)
    address: Optional[str] = None  # ray: join an existing cluster ("auto", "ray://head:10001"); None: start one
    # env.merge_hold_share of the training envs only: half the AVs reach the lane end unmerged, so the
    # decisions that matter most (within d of the merge point) are sampled although a policy that
    # merges early never drives there itself; evaluation always runs the paper's task (no holds)
    merge_hold_share: float = 0.5

    def __post_init__(self) -> None:
        one_of("collector.backend", self.backend, CollectorBackend)
        one_of("collector.on_worker_failure", self.on_worker_failure, WorkerFailure)
        for name in ("workers", "frames_per_batch", "total_frames"):
            integer(f"collector.{name}", getattr(self, name))
        integer("collector.max_restarts", self.max_restarts, minimum=0)
        positive("collector.cpus_per_worker", self.cpus_per_worker)
        fraction("collector.merge_hold_share", self.merge_hold_share)
        check(
            self.ray_num_cpus is None or (isinstance(self.ray_num_cpus, int) and self.ray_num_cpus > 0),
            "collector.ray_num_cpus",
            "must be null or an integer > 0",
            self.ray_num_cpus,
        )
        if self.backend == "ray":
            check(
                self.frames_per_batch % self.workers == 0,
                "collector.frames_per_batch",
                f"must be a multiple of collector.workers={self.workers} with collector=ray",
                self.frames_per_batch,
            )
            check(
                self.address is not None
                or self.ray_num_cpus is None
                or self.ray_num_cpus >= self.workers * self.cpus_per_worker,
                "collector.ray_num_cpus",
                f"must be >= collector.workers x collector.cpus_per_worker = {self.workers * self.cpus_per_worker:g}",
                self.ray_num_cpus,
            )
            if importlib.util.find_spec("ray") is None:
                raise ConfigError('collector=ray needs Ray, which is not installed: pip install -e ".[distributed]"')
        check_collector(self)  # CPUs (Ray) and memory (worker processes) of this machine


@dataclass
class LoggerConfig:
    backend: LoggerBackend = LoggerBackend.csv
    checkpoint_every: int = 5  # iterations between checkpoints
    keep_checkpoints: int = 3
    eval_every: int = 10  # iterations between greedy evaluations on eval_seeds (0 = never)
    eval_seeds: list[int] = field(default_factory=lambda: [900, 901])  # held out from training
    best_by: BestBy = BestBy.episode_reward  # validation: checkpoints ranked on eval_seeds (see BestBy)
    # a keep_lane drive on each seed (held out from training) gives the fixed probe of queue states whose
    # P(merge) is logged after every update (merge_rl/training/probe.py; merge action set only; [] = none)
    probe_seeds: list[int] = field(default_factory=lambda: [910])

    def __post_init__(self) -> None:
        one_of("logger.backend", self.backend, LoggerBackend)
        one_of("logger.best_by", self.best_by, BestBy)
        check(
            self.best_by != BestBy.validation or len(self.eval_seeds) > 0,
            "logger.eval_seeds",
            "must name at least one seed with logger.best_by=validation",
            self.eval_seeds,
        )
        # TensorBoard is a default dependency and W&B the [wandb] extra: say so before any SUMO starts
        package, install = {
            "tensorboard": ("tensorboard", "pip install tensorboard"),
            "wandb": ("wandb", 'pip install -e ".[wandb]"'),
        }.get(LoggerBackend(self.backend).value, (None, None))
        if package is not None and importlib.util.find_spec(package) is None:
            raise ConfigError(f"logger.backend={package} needs {package}, which is not installed: {install}")
        for name in ("checkpoint_every", "keep_checkpoints"):
            integer(f"logger.{name}", getattr(self, name))
        integer("logger.eval_every", self.eval_every, minimum=0)
