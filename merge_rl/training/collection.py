"""Where training's SUMO simulations run: local worker processes or Ray remote collectors.

Either way the loop gets ``[W, T]`` batches (one row per SUMO, ``[T]`` for a single local worker)
from a TorchRL collector: ``Collector`` in this process, ``MultiSyncCollector`` over local worker
processes, or ``torchrl.collectors.distributed.RayCollector`` in sync mode over remote collectors
(each a ``Collector`` with one SUMO) on a Ray cluster that it starts or joins (``collector.address``);
``workers x cpus_per_worker`` is checked against the cluster's CPUs before any remote collector
starts (:func:`check_ray_fit`), since Ray would otherwise wait for them for ever.

:func:`batches` owns the collector's lifetime: it pushes the learner's weights before each new
batch, and when a worker dies (killed, out of memory, SUMO crashed in it) it stops training with
a :class:`SumoError` or, with ``collector.on_worker_failure=restart``, drops the lost batch and
builds a fresh collector (new episode seeds) up to ``collector.max_restarts`` times.
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing
import queue
import sys
from typing import Callable, Iterator

from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

from merge_rl.config import CollectorBackend, Config, ConfigError, EnvConfig, WorkerFailure
from merge_rl.envs import MergeEnv
from merge_rl.envs.merge_env import sumo_options
from merge_rl.envs.sumo_session import SumoError, check_sumo_args
from merge_rl.limits import floor2
from merge_rl.models import rollout_policy


class _RemoteCollector(Collector):
    """The collector each Ray actor runs; Ray prefixes its log lines with this short repr."""

    def __repr__(self) -> str:
        return "SumoCollector"


class _LivenessCheckedSharedMem(SharedMemWeightSyncScheme):
    """TorchRL's shared-memory weight sync for local workers, except that it waits for a worker's
    acknowledgement only while that worker lives: the scheme's own wait has no timeout in its
    synchronous, non-atomic mode, so a worker killed while weights are being pushed would hang
    training forever, and torchrl has no public liveness hook (its atomic mode logs a stalled
    worker after a minute and goes on). Non-atomic (``atomic=False``, chosen explicitly): training
    alternates collection and optimisation, so workers never read weights mid-update, and the
    copy a private buffer would cost buys nothing. A worker's report that it could not apply the
    weights is raised."""

    def _wait_for_ack(self, worker_ids=None, timeout=None) -> None:
        procs = getattr(getattr(self, "context", None), "procs", None) or []
        targets = (
            list(self._ack_queues)
            if worker_ids is None
            else ([worker_ids] if isinstance(worker_ids, int) else list(worker_ids))
        )
        for i in targets:
            while True:
                try:
                    ack = self._ack_queues[i].get(timeout=0.5)
                    break
                except queue.Empty:
                    if i < len(procs) and not procs[i].is_alive():
                        raise RuntimeError(
                            f"At least one process failed: worker {i} (exit code {procs[i].exitcode})."
                        ) from None
            if isinstance(ack, str) and ack.startswith("failed"):
                raise RuntimeError(f"worker {i} could not apply the policy weights: {ack}")


def collector_seed(cfg: Config, iteration: int, restart: int = 0) -> int:
    """Seed of a collector built at ``iteration``: a resumed or restarted run draws new episodes."""
    return cfg.seed + 100_003 * iteration + 7_919 * restart


def training_env_config(cfg: Config):
    """The env of training's workers: ``cfg.env`` with the collector's exploring holds."""
    return dataclasses.replace(cfg.env, merge_hold_share=cfg.collector.merge_hold_share)


def make_collector(
    cfg: Config,
    actor,
    total_frames: int,
    iteration: int = 0,
    restart: int = 0,
    env_fn: Callable[[], EnvBase] | None = None,
):
    """The collector of ``cfg.collector`` running ``actor`` for ``total_frames`` env steps on
    ``env_fn``'s envs (default: SUMO's ``MergeEnv`` of :func:`training_env_config`).

    The collector runs the actor's lean rollout twin (:func:`merge_rl.models.rollout_policy`: the
    same parameters, the same draws), so the weights it pushes are the learner's."""
    c = cfg.collector
    actor = rollout_policy(actor)
    env_fn = env_fn or functools.partial(MergeEnv, training_env_config(cfg), seed=cfg.seed)
    if c.backend == CollectorBackend.ray:
        collector = _ray_collector(cfg, actor, env_fn, total_frames)
    elif c.workers == 1:
        collector = Collector(
            env_fn(),
            actor,
            frames_per_batch=c.frames_per_batch,
            total_frames=total_frames,
            device=COLLECTOR_DEVICE,
            auto_register_policy_transforms=False,
        )
    else:
        _use_a_start_method_torchrl_knows()
        collector = MultiSyncCollector(
            [env_fn] * c.workers,
            actor,
            frames_per_batch=c.frames_per_batch,
            total_frames=total_frames,
            cat_results="stack",
            device=COLLECTOR_DEVICE,
            weight_sync_schemes={"policy": _LivenessCheckedSharedMem(atomic=False)},
        )
    collector.set_seed(collector_seed(cfg, iteration, restart))
    return collector


#: Where collectors keep env, policy and batch. Named, not left to TorchRL to infer: a policy without
#: a device leaves the collector's carrier deviceless, and every step's snapshot is then copied
#: tensor by tensor by ``.to(storing_device)`` (~10% of a collection step at the default config).
COLLECTOR_DEVICE = "cpu"

REMOTE_MEMORY = 1024**3  # bytes of memory Ray reserves for each remote collector (one SUMO + the actor)


def _use_a_start_method_torchrl_knows() -> None:
    """Inside a joblib (loky) worker, start the local collector's workers with "spawn".

    torchrl 0.14 takes its multiprocessing context from the global start method, which a loky
    worker sets to "loky"; for a method it does not know, ``_make_process_no_warn_cls`` falls back
    to the plain ``multiprocessing.Process``, which the default (loky) context then launches with
    loky's Popen, which wants a ``LokyProcess``: ``AttributeError: '_ProcessNoWarn' object has no
    attribute 'env'``. "spawn" is torchrl's own default; the job owns its process, so setting the
    method there changes nothing for joblib, which starts its workers from the parent.
    """
    if multiprocessing.get_start_method(allow_none=True) not in (None, "spawn", "fork", "forkserver"):
        multiprocessing.set_start_method("spawn", force=True)


def _ray_collector(cfg: Config, actor, env_fn: Callable, total_frames: int):
    from torchrl._comm.ray_runtime import _RayRuntimeLease
    from torchrl.collectors.distributed import RayCollector

    c = cfg.collector
    # joining a cluster: its resources are its own; starting one: num_cpus as configured (None = all)
    init = {"address": c.address} if c.address else {"num_cpus": c.ray_num_cpus, "include_dashboard": False}
    # RayCollector's own lease on the Ray runtime (torchrl's, so that Ray is shut down exactly when
    # the collector started it), taken first: the fit is checked before any remote collector exists
    lease = _RayRuntimeLease.acquire(init)
    try:
        check_ray_fit(c.workers, c.cpus_per_worker)
        collector = RayCollector(
            [env_fn] * c.workers,
            actor,
            frames_per_batch=c.frames_per_batch,
            total_frames=total_frames,
            collector_class=_RemoteCollector,
            collector_kwargs={"auto_register_policy_transforms": False},
            sync=True,
            ray_init_config=init,
            remote_configs={"num_cpus": c.cpus_per_worker, "memory": REMOTE_MEMORY},
        )
    finally:
        lease.release()  # the collector holds its own; on a refusal this shuts a Ray started here down
    collector.update_policy_weights_()  # the remote actors start from the learner's weights
    return collector


def check_ray_fit(workers: int, cpus_per_worker: float) -> None:
    """Refuse (:class:`ConfigError`, one line) remote collectors that the Ray cluster cannot hold.

    Ray queues an actor whose resources no node has for ever, without a word; a cluster that has
    the resources but lends them to other jobs now gets a one-line warning instead of silence.
    """
    import ray

    total, free = ray.cluster_resources(), ray.available_resources()
    cpus, asked = total.get("CPU", 0.0), workers * cpus_per_worker
    if asked > cpus + 1e-9:
        fraction = floor2(cpus / workers)
        hint = (
            f"lower collector.workers to {int(cpus // cpus_per_worker)}"
            if cpus >= cpus_per_worker
            else "lower collector.workers"
        )
        if fraction > 0:
            hint += f", or share CPUs with a fractional collector.cpus_per_worker={fraction:g}"
        raise ConfigError(
            f"collector.workers x collector.cpus_per_worker = {workers} x {cpus_per_worker:g} = "
            f"{asked:g} CPUs do not fit the Ray cluster's {cpus:g} CPUs: {hint}"
        )
    memory, needed = total.get("memory", 0.0), workers * REMOTE_MEMORY
    if needed > memory:
        raise ConfigError(
            f"collector.workers={workers} remote collectors need {needed / 1024**3:.0f} GiB of Ray "
            f"memory (1 GiB each), the Ray cluster has {memory / 1024**3:.1f} GiB: lower collector.workers"
        )
    if asked > free.get("CPU", 0.0) + 1e-9:
        print(
            f"warning: the Ray cluster lends {cpus - free.get('CPU', 0.0):g} of its {cpus:g} CPUs to other "
            f"jobs; the {workers} remote collectors wait until {asked:g} are free",
            file=sys.stderr,
            flush=True,
        )


def worker_failure(exc: BaseException) -> str | None:
    """What died, if ``exc`` is a collector worker's death; None for any other error."""
    if isinstance(exc, RuntimeError) and "process failed" in str(exc):  # MultiSyncCollector
        return str(exc).strip()
    if "ray" in sys.modules:
        from ray.exceptions import RayError

        if isinstance(exc, RayError):  # a remote collector died or raised (its SUMO error included)
            return str(exc).strip().splitlines()[0]
    return None


def batches(
    cfg: Config,
    actor,
    counters: dict,
    on_restart: Callable[[str], None] = print,
    env_fn: Callable[[], EnvBase] | None = None,
) -> Iterator[TensorDictBase]:
    """Training batches until ``collector.total_frames``; see the module docstring for failures.

    ``counters`` (``iteration``, ``frames``) are the loop's, read when a collector is (re)built.
    """
    c, restarts = cfg.collector, 0
    while c.total_frames - counters["frames"] >= c.frames_per_batch:
        collector = make_collector(
            cfg, actor, c.total_frames - counters["frames"], counters["iteration"], restarts, env_fn
        )
        try:
            for batch in collector:
                yield batch
                _push_weights(collector)  # the learner optimised while we were suspended
            return
        except Exception as exc:
            what = worker_failure(exc)
            if what is None:
                raise
            if c.on_worker_failure == WorkerFailure.restart and restarts < c.max_restarts:
                restarts += 1
                on_restart(
                    f"a collector worker died ({what}); restart {restarts} of {c.max_restarts} "
                    f"at {counters['frames']} frames, the batch in progress is dropped"
                )
                continue
            raise SumoError(f"a collector worker died ({what} Its SUMO error, if any, is printed above.)") from exc
        finally:
            _shutdown(collector)


def _push_weights(collector) -> None:
    """``update_policy_weights_()``, after checking that the local workers are alive."""
    for i, proc in enumerate(getattr(collector, "procs", None) or []):
        if not proc.is_alive():
            raise RuntimeError(f"At least one process failed: worker {i} (exit code {proc.exitcode}).")
    collector.update_policy_weights_()


def _shutdown(collector) -> None:
    """Stop ``collector``'s workers; a collector whose worker already died may fail to stop cleanly."""
    try:
        collector.shutdown()
    except Exception as exc:  # the original failure is what matters to the user
        print(f"warning: collector shutdown failed: {exc}", file=sys.stderr)


def check_sumo_extra_args(env: EnvConfig) -> None:
    """``env.sumo_extra_args`` that SUMO accepts on the command line the env runs
    (:func:`merge_rl.envs.merge_env.sumo_options`), else one :class:`ConfigError` with SUMO's reason
    (:func:`merge_rl.envs.sumo_session.check_sumo_args`), before any worker starts (SUMO would refuse
    them in every worker, with a traceback)."""
    if env.sumo_extra_args:
        check_sumo_args(sumo_options(env, env.road_model.net_file))
