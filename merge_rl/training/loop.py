"""The training loop: MA-POCA (or any registered algorithm) on the SUMO merge scenario.

    python -m merge_rl.train                       # default config (conf/config.yaml)
    python -m merge_rl.train experiment=smoke      # a few real iterations, CI-sized
    python -m merge_rl.train algo=mappo seed=3 collector.workers=2
    python -m merge_rl.train collector=ray collector.workers=8   # Ray remote collectors
    python -m merge_rl.train resume=runs/2026-12-12_12-00-00    # its stored config, to its own total_frames
    python -m merge_rl.train resume=runs/2026-12-12_12-00-00 collector.total_frames=400000   # extended

One loop, :func:`train`, read top to bottom (CleanRL's shape, TorchRL's pieces); its phases are the
short functions after it: collect a ``[W, T]`` batch (:func:`merge_rl.training.collection.batches`:
``Collector`` / ``MultiSyncCollector`` / ``RayCollector``, one SUMO per worker) -> targets and
epochs of minibatch updates (:func:`learn`) -> diagnostics -> log -> checkpoint -> greedy evaluation
on held-out seeds. ``train(cfg, env_fn=...)`` runs the same loop on any env of the agent-slot
contract (the synthetic games of :mod:`merge_rl.envs.synthetic`; no evaluation, no traffic stats).

The run folder holds ``config.yaml`` (resolved), ``scalars/*.csv`` (TorchRL's CSV logger, one file
per metric, x = environment steps), ``checkpoints/`` (``torchrl.checkpoint``: atomic writes,
rotation, best-so-far by training's episode reward or, with ``logger.best_by=validation``, by the
team return on the held-out ``logger.eval_seeds`` scored at every checkpoint; fsynced by
:mod:`merge_rl.training.checkpoints`) and ``learning_curve.png``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

from merge_rl.composition import compose
from merge_rl.config import (
    CONF_DIR,
    ActionSet,
    AlgoConfig,
    Backend,
    BestBy,
    CollisionAction,
    Config,
    ConfigError,
    EnvConfig,
    LoggerBackend,
    LRSchedule,
    TrainingError,
    to_config,
)
from merge_rl.envs import MergeEnv
from merge_rl.envs.summary import episode_summary
from merge_rl.envs.sumo_session import SumoError, SumoOptions, check_sumo_args
from merge_rl.models import rollout_policy
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import (
    CHECKPOINTS,
    VALIDATION_RETURNS,
    DurableCheckpoint,
    checkpoint_config,
    resolve_checkpoint,
)
from merge_rl.training.collection import batches
from merge_rl.training.curves import learning_curve
from merge_rl.training.diagnostics import (
    EpisodeTracker,
    batch_stats,
    policy_kl,
    target_stats,
    team_rewards,
    traffic_stats,
)
from merge_rl.training.probe import keep_lane_states, merge_probe

#: ``learner_threads=None``: at most this process's CPUs, at most torch's default at import (it honours
#: OMP_NUM_THREADS, which launchers such as Ray set per job), so that parallel jobs on one machine
#: do not oversubscribe it; read once, before any ``train`` call sets the threads to 1. Of those, the
#: ones no other process is running on when an update starts (:func:`idle_cpus`).
DEFAULT_LEARNER_THREADS = min(len(os.sched_getaffinity(0)), torch.get_num_threads())


def idle_cpus(limit: int, samples: int = 3) -> int:
    """How many of ``limit`` CPUs no other thread is running on now: ``limit`` minus the runnable
    threads other than this one (``/proc/loadavg``'s running count, the largest of a few samples
    1 ms apart), at least 1; ``limit`` where Linux's count is not available.

    Why: torch's intra-op threads meet at a barrier after every operation, and the update runs
    thousands of small ones; with a thread whose CPU another process holds, each barrier waits for a
    scheduler time slice. Measured on 2 cores with one other busy process (a recorded default batch,
    ``benchmarks/profile_update.py``'s phase): 2 threads 41-58 s, 1 thread 3.2 s; on the idle machine
    2 threads beat 1 (cooperative update 8.9 vs 12.2 s per iteration).
    """
    try:
        running = 0
        for i in range(samples):
            if i:
                time.sleep(0.001)
            with open("/proc/loadavg") as f:
                running = max(running, int(f.read().split()[3].split("/")[0]))
    except (OSError, ValueError, IndexError):
        return limit
    return max(1, min(limit, limit - (running - 1)))


def train(
    cfg: Config | DictConfig, env_fn: Callable[[], EnvBase] | None = None, overrides: list[str] | None = None
) -> dict:
    """Run the training of ``cfg``; returns ``{"run_dir", "final", "history"}`` (the last
    iteration's record and ``{key: [value per iteration]}`` of this call's iterations).

    ``env_fn``: a factory of the env to train on instead of SUMO's ``MergeEnv`` (see the module
    docstring); ``cfg.env`` is then unused. With ``cfg.resume`` the run continues with the config
    stored in its checkpoint, ``overrides`` on top (:func:`resumed_config`; default: the Hydra app's
    command line). ``cfg`` may be the composed, not yet validated config (the app's): a resumed
    run is validated as merged, so that ``resume=RUN collector.total_frames=N`` is checked against
    the run's own batch size, not the default's.
    """
    run_dir = _run_dir(cfg)
    if cfg.resume:  # before anything is written into the run folder
        cfg, changed = resumed_config(cfg, overrides if overrides is not None else _app_overrides())
        print(f"resume: continuing {run_dir} with its stored config (overrides: {', '.join(changed) or 'none'})")
    cfg = to_config(cfg)
    validating = cfg.logger.best_by == BestBy.validation
    if validating and env_fn is not None:
        raise ConfigError(
            "logger.best_by=validation scores checkpoints on SUMO's MergeEnv; "
            "with another env (env_fn) use logger.best_by=episode_reward"
        )
    if env_fn is None:
        check_sumo_extra_args(cfg.env)  # SUMO refuses them in every worker, with a traceback, otherwise
    # One thread while the SUMO workers run (on 2 shared cores intra-op threads then cost more than
    # they give); `learner_threads` while optimising, when the workers wait for the next batch.
    learner_threads = cfg.learner_threads  # None: the idle ones of DEFAULT_LEARNER_THREADS, per update
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    c, a = cfg.collector, cfg.algo

    actor, loss = build_learner(cfg, env_fn() if env_fn else MergeEnv(cfg.env))  # specs only: no SUMO starts
    optimiser, scheduler = make_optimiser(loss, a, n_iterations=max(1, c.total_frames // c.frames_per_batch))
    counters = {"iteration": 0, "frames": 0}
    checkpoint = DurableCheckpoint(
        loss=loss,
        optimiser=optimiser,
        scheduler=scheduler,
        rng=GlobalRNGState(),
        config=json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
    )
    rotation = CheckpointRotation(
        run_dir / CHECKPOINTS, keep_last=cfg.logger.keep_checkpoints, keep_best=("episode_reward", "max")
    )
    trained_s = _restore(cfg, run_dir, checkpoint, counters) if cfg.resume else 0.0
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))
    backend = LoggerBackend(cfg.logger.backend).value
    logger = get_logger(
        backend,
        logger_name=str(run_dir.parent),
        experiment_name=run_dir.name,
        **({"wandb_kwargs": {"offline": True}} if backend == "wandb" else {}),
    )
    if c.total_frames - counters["frames"] < c.frames_per_batch:
        print(f"nothing to do: {counters['frames']} of {c.total_frames} frames already trained")
        return {"run_dir": str(run_dir), "final": {}, "history": {}}
    buffer = make_buffer(c.frames_per_batch, a.minibatch_size)
    probe = probe_states(cfg) if env_fn is None else None
    episodes, score, record, faulty, history = EpisodeTracker(), None, {}, 0, defaultdict(list)
    steps_per_episode = cfg.env.episode_s / cfg.env.action_interval_s

    bar = tqdm(total=c.total_frames, initial=counters["frames"], unit="step", dynamic_ncols=True)
    t_collect = time.perf_counter()
    start = t_collect - trained_s  # a resumed run's wall-clock goes on from its checkpoint's
    stream = batches(
        cfg, actor, counters, env_fn=env_fn, on_restart=lambda msg: tqdm.write(f"warning: {msg}", file=sys.stderr)
    )
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        for batch in stream:
            collect_s = time.perf_counter() - t_collect
            t0 = time.perf_counter()
            threads = learner_threads or idle_cpus(DEFAULT_LEARNER_THREADS)
            with torch_threads(threads):  # the workers wait meanwhile: their cores are free
                record = learn(loss, optimiser, buffer, batch, actor, a)
            record["learner_threads"] = threads
            faulty = faulty + 1 if record["skipped_steps"] > 0 else 0
            if faulty >= a.max_faulty_iterations:  # repeated numerical faults: stop, keep the last good state
                raise TrainingError(
                    f"non-finite loss or gradient in {faulty} consecutive iterations (iteration "
                    f"{counters['iteration'] + 1}); stopped. Last good checkpoint: {rotation.latest()}; "
                    "lower algo.lr or check the rewards"
                )
            scheduler.step()
            counters["iteration"] += 1
            counters["frames"] += batch.numel()
            finished = episodes.update(batch)
            record.update(
                batch_stats(batch),
                **traffic_stats(batch),
                collect_s=collect_s,
                optimise_s=time.perf_counter() - t0,
                lr=scheduler.get_last_lr()[0],
                **merge_probe(actor, probe),
            )
            if finished:
                record["episode_reward"] = sum(finished) / len(finished)
            if not validating:  # best-checkpoint score: the latest finished episodes (an estimate before the first one)
                score = record.get(
                    "episode_reward", score if score is not None else record["team_reward"] * steps_per_episode
                )
            if env_fn is None and cfg.logger.eval_every and counters["iteration"] % cfg.logger.eval_every == 0:
                record.update(evaluate_greedy(actor, cfg))
            last = counters["frames"] + c.frames_per_batch > c.total_frames
            save = counters["iteration"] % cfg.logger.checkpoint_every == 0 or last
            per_seed = None
            if save and validating:  # the checkpoint about to be written, scored on the validation seeds
                t0 = time.perf_counter()
                scored = validate(actor, cfg)
                per_seed = scored.pop(VALIDATION_RETURNS)
                record.update(scored, validate_s=time.perf_counter() - t0)
                score = record["validation_return"]
            record["wall_s"] = time.perf_counter() - start
            log_iteration(logger, bar, history, record, counters, batch.numel())
            if save:
                rotation.save(
                    checkpoint,
                    step=counters["frames"],
                    metadata={
                        "counters": dict(counters),
                        "wall_s": record["wall_s"],
                        "episode_reward": score,
                        "scored_by": BestBy(cfg.logger.best_by).value,
                        **({VALIDATION_RETURNS: per_seed} if per_seed else {}),
                    },
                )
            t_collect = time.perf_counter()
    except KeyboardInterrupt:  # SIGINT / SIGTERM: keep what was trained, then stop
        # not validated (a stop must be quick): never the best under best_by=validation, still the latest
        rotation.save(
            checkpoint,
            step=counters["frames"],
            metadata={
                "counters": dict(counters),
                "wall_s": time.perf_counter() - start,
                "episode_reward": UNSCORED if validating else score or 0.0,
                "scored_by": BestBy(cfg.logger.best_by).value,
            },
        )
        print(f"interrupted: checkpoint written at {counters['frames']} frames; continue with resume={run_dir}")
        raise
    except SumoError as exc:  # SUMO failed, in this process or in a collector worker
        if rotation.latest() is None:  # nothing trained yet: nothing to resume
            raise
        raise SumoError(f"{exc} Last checkpoint: {rotation.latest()}; continue with resume={run_dir}") from exc
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
        bar.close()
        stream.close()  # shuts the collector down
    _save_learning_curve(run_dir)
    return {"run_dir": str(run_dir), "final": record, "history": dict(history)}


#: the score of a checkpoint written on a stop under ``logger.best_by=validation`` (the lowest
#: finite number: torchrl's rotation wants one, and it ranks below every validated checkpoint)
UNSCORED = -sys.float_info.max


@contextlib.contextmanager
def torch_threads(n: int):
    """torch's intra-op threads set to ``n`` inside the block, restored after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# -- phases ------------------------------------------------------------------------------------
def make_optimiser(loss: LossModule, a: AlgoConfig, n_iterations: int):
    """Adam over every parameter of ``loss`` and the ``algo.lr_schedule`` (stepped once per iteration).

    ``foreach=True``: torch's multi-tensor Adam, the same arithmetic as its per-parameter loop (the
    CPU default; bit-identical parameters after an update) in a few fused calls over the ~50
    parameter tensors instead of ~15 operations each: a third less optimiser time per step."""
    optimiser = torch.optim.Adam(loss.parameters(), lr=a.lr, foreach=True)
    linear = a.lr_schedule == LRSchedule.linear
    schedule = (lambda i: max(0.0, 1.0 - i / n_iterations)) if linear else (lambda i: 1.0)
    return optimiser, torch.optim.lr_scheduler.LambdaLR(optimiser, schedule)


def learn(
    loss: LossModule,
    optimiser: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    batch: TensorDictBase,
    actor,
    a: AlgoConfig,
) -> dict[str, float]:
    """One iteration's learning on ``batch``: targets on the ``[*B, T]`` batch, flattened into the
    on-policy buffer, ``a.epochs`` of minibatch updates; returns the update's diagnostics."""
    loss.compute_targets(batch)
    buffer.empty()
    buffer.extend(batch.reshape(-1))
    targets = target_stats(batch)
    record = optimise(
        loss, optimiser, buffer, epochs=a.epochs, minibatch_size=a.minibatch_size, max_grad_norm=a.max_grad_norm
    )
    record.update(targets, policy_kl=policy_kl(actor, batch))
    return record


def make_buffer(frames_per_batch: int, minibatch_size: int) -> ReplayBuffer:
    """On-policy buffer over one flattened batch, sampled without replacement."""
    return ReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(), batch_size=minibatch_size
    )


def module_parameters(loss: LossModule) -> dict[str, list[torch.nn.Parameter]]:
    """``{"actor": [...], "critic": [...]}``: the loss's parameters by network (critic = every
    parameter not of the actor), clipped separately: the critic's gradient norm is orders of
    magnitude above the actor's, so one clip over both would shrink the actor's step."""
    groups: dict[str, list[torch.nn.Parameter]] = {"actor": [], "critic": []}
    for name, p in loss.named_parameters():
        groups["actor" if name.startswith("actor_network") else "critic"].append(p)
    return groups


def loss_keys(loss: LossModule, out: TensorDictBase) -> tuple[str, ...]:
    """The terms of ``out`` to backpropagate: ``POCALoss.LOSS_TERMS`` (its ``loss_value`` and
    ``loss_baseline`` are detached diagnostics), else every ``loss_*`` entry (TorchRL's PPO)."""
    terms = getattr(loss, "LOSS_TERMS", None)
    return tuple(terms) if terms else tuple(k for k in out.keys() if k.startswith("loss_"))


def optimise(
    loss: LossModule,
    optimiser: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    *,
    epochs: int,
    minibatch_size: int,
    max_grad_norm: float,
) -> dict[str, float]:
    """``epochs`` passes of minibatch updates over the ``len(buffer)`` steps in ``buffer`` (whose
    targets are already computed). Gradients are norm-clipped to ``max_grad_norm`` per network
    (:func:`module_parameters`). Returns the mean of every scalar loss output, plus ``loss``
    (the summed terms), ``grad_norm_actor`` / ``grad_norm_critic`` (before clipping) and
    ``skipped_steps``: minibatches whose loss or gradient was not finite, skipped without
    touching the parameters."""
    groups = module_parameters(loss)
    sums: dict[str, float] = defaultdict(float)
    n = 0
    for _ in range(epochs):
        for _ in range(max(1, len(buffer) // minibatch_size)):
            out = loss(buffer.sample())
            total = sum(out.get(k) for k in loss_keys(loss, out))
            optimiser.zero_grad(set_to_none=True)
            if not torch.isfinite(total):  # a numerical fault: skip the step, count it
                sums["skipped_steps"] += 1
                continue
            total.backward()
            norms = {name: torch.nn.utils.clip_grad_norm_(ps, max_grad_norm) for name, ps in groups.items() if ps}
            if not all(torch.isfinite(v) for v in norms.values()):
                optimiser.zero_grad(set_to_none=True)
                sums["skipped_steps"] += 1
                continue
            optimiser.step()
            for key, value in out.items():
                if isinstance(value, torch.Tensor) and value.numel() == 1:
                    sums[key] += float(value.detach())
            sums["loss"] += float(total.detach())
            for name, norm in norms.items():
                sums[f"grad_norm_{name}"] += float(norm)
            n += 1
    skipped = sums.pop("skipped_steps", 0.0)
    return {**{k: v / max(n, 1) for k, v in sums.items()}, "skipped_steps": skipped}


def log_iteration(logger, bar, history: dict, record: dict, counters: dict, frames: int) -> None:
    """Every scalar of ``record`` to the logger (x = env steps) and the history; the progress bar."""
    for key, value in record.items():
        logger.log_scalar(key, value, step=counters["frames"])
        history[key].append(value)
    bar.update(frames)
    postfix = dict(
        it=counters["iteration"],
        reward=f"{record.get('episode_reward', float('nan')):.2f}",
        H=f"{record.get('entropy', float('nan')):.3f}",
        ev=f"{record.get('explained_variance', float('nan')):.2f}",
    )
    if "merge_rate" in record:
        postfix["merge"] = f"{record['merge_rate']:.2f}"
    bar.set_postfix(**postfix)


def side_env(cfg: Config) -> MergeEnv:
    """An env of ``cfg.env`` beside training's collection: TraCI when the collector runs in this
    process (it holds the one libsumo), libsumo otherwise."""
    in_process = cfg.collector.backend == "local" and cfg.collector.workers == 1
    return MergeEnv(dataclasses.replace(cfg.env, backend=Backend.traci if in_process else Backend.libsumo))


def probe_states(cfg: Config) -> TensorDictBase | None:
    """The fixed probe of :mod:`merge_rl.training.probe` on ``cfg.logger.probe_seeds`` (None: no probe)."""
    if not cfg.logger.probe_seeds or cfg.env.actions != ActionSet.merge:
        return None
    env = side_env(cfg)
    try:
        with torch.random.fork_rng():  # training's own draws untouched
            return keep_lane_states(env, cfg.logger.probe_seeds, cfg.env.reward.merge_threshold_m)
    finally:
        env.close()


def _eval_episodes(policy, cfg: Config, seeded: bool) -> list[TensorDictBase]:
    """One episode of ``policy`` per seed of ``cfg.logger.eval_seeds`` (held out from training),
    without gradients; ``seeded``: torch seeded by each seed for the policy's draws, the caller's
    random state restored after, so that training's own draws are untouched.

    TraCI when the collector runs in this process (it holds the one libsumo), libsumo otherwise.
    """
    env = side_env(cfg)
    episodes = []
    try:
        with torch.no_grad(), torch.random.fork_rng():
            for seed in cfg.logger.eval_seeds:
                env.set_seed(seed)
                if seeded:
                    torch.manual_seed(seed)
                episodes.append(env.rollout(10**7, policy, break_when_any_done=True))
    finally:
        env.close()
    return episodes


def evaluate_greedy(actor, cfg: Config) -> dict[str, float]:
    """Mean episode metrics (``eval_*``) of the greedy ``actor`` on ``cfg.logger.eval_seeds``."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rows = [
            episode_summary(r.get(("next", "metrics")), cfg.env.episode_s) for r in _eval_episodes(actor, cfg, False)
        ]
    return {f"eval_{k}": sum(row[k] for row in rows) / len(rows) for k in rows[0]} if rows else {}


def validate(actor, cfg: Config) -> dict[str, float]:
    """The checkpoint score of ``logger.best_by=validation``: ``validation_return``, the mean team
    return per episode on ``cfg.logger.eval_seeds`` (the quantity training maximises), plus
    ``validation_mean_delay_s`` and the per-seed returns (``validation_returns``). The policy acts as the evaluation's default trained policy does:
    sampling under ``env.actions=cooperative`` (``trained_sampled``), greedy otherwise; the draws are
    seeded by each seed, so every checkpoint meets the same traffic and random stream."""
    sampled = cfg.env.actions == ActionSet.cooperative
    mode = ExplorationType.RANDOM if sampled else ExplorationType.DETERMINISTIC
    with set_exploration_type(mode):
        episodes = _eval_episodes(rollout_policy(actor), cfg, seeded=True)
    returns = [float(team_rewards(r).sum()) for r in episodes]
    delays = [episode_summary(r.get(("next", "metrics")), cfg.env.episode_s)["mean_delay_s"] for r in episodes]
    return {
        "validation_return": sum(returns) / len(returns),
        "validation_mean_delay_s": sum(delays) / len(delays),
        VALIDATION_RETURNS: returns,  # per seed, in the checkpoint's metadata: the paired choice of a checkpoint
    }


def check_sumo_extra_args(env: EnvConfig) -> None:
    """``env.sumo_extra_args`` that SUMO accepts on the command line the env runs, else one
    :class:`ConfigError` with SUMO's reason (:func:`merge_rl.envs.sumo_session.check_sumo_args`)."""
    if env.sumo_extra_args:
        check_sumo_args(
            SumoOptions(
                net_file=env.road_model.net_file,
                step_length_s=env.step_length_s,
                time_to_teleport_s=env.time_to_teleport_s,
                collision_action=CollisionAction(env.collision_action).value,
                emergency_decel_mps2=env.emergency_decel_mps2,
                extra_args=tuple(env.sumo_extra_args),
            )
        )


# -- the run folder: where, resume, curve -------------------------------------------------------
def _run_dir(cfg: Config) -> Path:
    if cfg.resume:
        path = Path(cfg.resume)
        if not path.exists():
            raise ConfigError(f"resume must be a run folder or checkpoint, got {cfg.resume!r} (not found)")
        return path.parent.parent if Checkpoint.is_checkpoint(path) else path
    if cfg.run_dir:
        return Path(cfg.run_dir)
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not inside a Hydra app (notebooks, tests)
        return Path("runs") / time.strftime("%Y-%m-%d_%H-%M-%S")


#: fields that shape the learner's weights or the tensors they act on (observation, action, agent
#: slots): a resumed run keeps its checkpoint's; a prefix ending in "." names a whole group
SHAPE_FIELDS = (
    "model.",
    "algo.name",
    "env.max_agents",
    "env.max_neighbours",
    "env.actions",
    "env.observation",
    "env.merge_broadcast_m",
)
#: where a resumed run is and what it resumes: the command line's, never the stored ones
RUN_FIELDS = ("resume", "run_dir")


def resumed_config(cfg: Config | DictConfig, overrides: list[str] | None) -> tuple[Config, list[str]]:
    """The config of ``cfg.resume``'s run: the one stored in its latest checkpoint, with the fields
    that ``overrides`` set (Hydra overrides; None: every field where ``cfg`` differs from the
    defaults) taken from ``cfg``; and those changes as ``field=value``. An override of a field of
    :data:`SHAPE_FIELDS` that differs from the checkpoint's is refused (else a torch shape error)."""
    path = resolve_checkpoint(cfg.resume, "latest", field="resume")  # ConfigError if there is none
    stored = checkpoint_config(path)
    ours, theirs = _leaves(cfg), _leaves(stored)
    keys = _overridden_keys(ours, overrides)
    merged = {k: v for k, v in theirs.items() if not any(_under(k, key) for key in keys)}
    merged.update({k: v for k, v in ours.items() if any(_under(k, key) for key in keys)})
    diff = [
        f"{k}={theirs.get(k)!r} (this run: {merged.get(k)!r})"
        for k in sorted(set(theirs) | set(merged))
        if any(_under(k, f.rstrip(".")) for f in SHAPE_FIELDS) and theirs.get(k) != merged.get(k)
    ]
    if diff:
        raise ConfigError(
            f"resume: checkpoint {str(path)!r} was trained with {', '.join(diff)}; "
            "resume with the same model, algo and observation sizes (or start a new run)"
        )
    merged.update({k: ours.get(k) for k in RUN_FIELDS})
    changed = [
        f"{k}={_show(merged[k])}"
        for k in sorted(merged)
        if not _under(k, "env.road")
        and not _under(k, "env.drivers")
        and k not in RUN_FIELDS
        and merged[k] != theirs.get(k)
    ]
    schema = OmegaConf.merge(OmegaConf.structured(Config), {"algo": OmegaConf.structured(type(stored.algo))})
    return to_config(OmegaConf.merge(schema, _nested(merged))), changed


def compose_unvalidated(overrides: list[str] | None = None) -> DictConfig:
    """``conf/config.yaml`` with ``overrides``, composed but not yet validated (the algorithms'
    schemas are registered: this module imports :mod:`merge_rl.objectives`): what :func:`train`
    takes from the Python API, as from the app, so that a resumed run is validated as merged."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return hydra_compose("config", overrides=list(overrides or []))
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        return hydra_compose("config", overrides=list(overrides or []))


def _app_overrides() -> list[str] | None:
    """The overrides of the Hydra app's command line; None outside an app."""
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else None


def _leaves(cfg) -> dict:
    """``{"group.field": value}`` of a config (nested dicts flattened; lists are values), as stored."""
    tree = (
        OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        if isinstance(cfg, DictConfig)
        else dataclasses.asdict(cfg)
    )

    def walk(node, prefix):
        for key, value in node.items():
            if isinstance(value, dict) and value:
                yield from walk(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", value

    return dict(walk(json.loads(json.dumps(tree, default=str)), ""))


def _nested(leaves: dict) -> dict:
    tree: dict = {}
    for key, value in leaves.items():
        *groups, name = key.split(".")
        node = tree
        for group in groups:
            node = node.setdefault(group, {})
        node[name] = value
    return tree


def _under(key: str, prefix: str) -> bool:
    return key == prefix or key.startswith(prefix + ".")


def _show(value) -> str:
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def _overridden_keys(ours: dict, overrides: list[str] | None) -> set[str]:
    """The fields that ``overrides`` set: a key's own (the road's in both ``road`` and ``env.road``),
    a config group's those where its option differs from the defaults (``experiment=smoke``: its
    fields, ``algo=mappo``: ``algo.name``...); None: where ``ours`` differs from the defaults."""
    defaults = _leaves(compose([]))
    if overrides is None:
        return {k for k in set(ours) | set(defaults) if ours.get(k) != defaults.get(k)} - set(RUN_FIELDS)
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys: set[str] = set()
    for o in OverridesParser.create().parse_overrides(list(overrides)):
        key = o.key_or_group
        if key.split("/")[0] == "hydra" or key.split(".")[0] == "hydra" or key in RUN_FIELDS:
            continue
        if (CONF_DIR / key).is_dir():  # a config group: the fields its option sets
            option = _leaves(compose([o.input_line]))
            keys |= {k for k in set(option) | set(defaults) if option.get(k) != defaults.get(k)} - set(RUN_FIELDS)
            continue
        keys.add(key)
        for a, b in (
            ("road", "env.road"),
            ("env.road", "road"),
            ("drivers", "env.drivers"),
            ("env.drivers", "drivers"),
        ):
            if _under(key, a):
                keys.add(b + key[len(a) :])
    return keys


def _restore(cfg: Config, run_dir: Path, checkpoint: Checkpoint, counters: dict) -> float:
    """Load the latest checkpoint of ``cfg.resume`` into the learner and ``counters``; the seconds
    of training it holds (0 for a checkpoint that does not record them)."""
    path = resolve_checkpoint(cfg.resume, "latest", field="resume")
    try:
        checkpoint.load(path, components=["loss", "optimiser", "scheduler", "rng"])
    except RuntimeError as exc:  # weights of another env's observation (e.g. a synthetic game's run)
        if "size mismatch" not in str(exc):
            raise
        first = next(line.strip() for line in str(exc).splitlines() if "size mismatch" in line)
        raise ConfigError(
            f"resume: checkpoint {str(path)!r} holds weights of other shapes than this run's env and model ({first})"
        ) from None
    metadata = Checkpoint.manifest(path)["metadata"]
    counters.update(metadata["counters"])
    _truncate_scalars(run_dir, counters["frames"])
    return float(metadata.get("wall_s", 0.0))


def _truncate_scalars(run_dir: Path, frames: int) -> None:
    """Drop log rows written after the checkpoint we resume from, so no iteration is logged twice."""
    for f in (run_dir / "scalars").rglob("*.csv"):
        rows = [r for r in f.read_text().splitlines() if r and int(float(r.split(",")[0])) <= frames]
        f.write_text("".join(r + "\n" for r in rows))


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def _save_learning_curve(run_dir: Path) -> None:
    f = run_dir / "scalars" / "episode_reward.csv"
    if not f.is_file():
        return
    rows = [tuple(map(float, r.split(","))) for r in f.read_text().splitlines() if r]
    fig = learning_curve({"train": ([r[0] for r in rows], [r[1] for r in rows])}, title=run_dir.name)
    fig.savefig(run_dir / "learning_curve.png", dpi=120)
