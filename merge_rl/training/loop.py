"""The training loop: MA-POCA (or any registered algorithm) on the SUMO merge scenario.

    python -m merge_rl.train                       # default config (conf/config.yaml)
    python -m merge_rl.train experiment=smoke      # a few real iterations, CI-sized
    python -m merge_rl.train algo=mappo seed=3 collector.workers=2
    python -m merge_rl.train collector=ray collector.workers=8   # Ray remote collectors
    python -m merge_rl.train resume=runs/2026-12-12_12-00-00    # its stored config, to its own total_frames

One loop, :func:`train`, read top to bottom (CleanRL's shape, TorchRL's pieces, as in TorchRL's
``sota-implementations`` scripts); each phase of an iteration is a short function of its own module:

- collect: a ``[W, T]`` batch (:func:`merge_rl.training.collection.batches`: ``Collector`` /
  ``MultiSyncCollector`` / ``RayCollector``, one SUMO per worker);
- update: targets and epochs of minibatch steps on the learner's threads
  (:func:`merge_rl.training.update.update`);
- measure: what the batch and the update say (:mod:`merge_rl.training.diagnostics`, the probe);
- held-out: greedy evaluation on held-out seeds and, under ``logger.best_by=validation``, the score
  of the checkpoint about to be written (:mod:`merge_rl.training.heldout`);
- log: every scalar, the progress bar (:mod:`merge_rl.training.logs`);
- checkpoint: :func:`merge_rl.training.checkpoints.save_checkpoint`.

``train`` takes a finished :class:`~merge_rl.config.Config`: a resumed run's (its stored config,
the overrides on top) is worked out before, by :func:`merge_rl.training.resume.finished_config`;
``train`` loads its checkpoint (:func:`merge_rl.training.resume.restore`). ``train(cfg, env_fn=...)``
runs the same loop on any env of the agent-slot contract (the synthetic games of
:mod:`merge_rl.envs.synthetic`; no evaluation, no traffic stats).

The run folder holds ``config.yaml`` (resolved), ``scalars/*.csv`` (TorchRL's CSV logger, one file
per metric, x = environment steps), ``checkpoints/`` (``torchrl.checkpoint``: atomic writes,
rotation, best-so-far by training's episode reward or, with ``logger.best_by=validation``, by the
team return on the held-out ``logger.eval_seeds`` scored at every checkpoint; fsynced by
:mod:`merge_rl.training.checkpoints`) and ``learning_curve.png``.
"""

from __future__ import annotations

import signal
import sys
import time
from collections import defaultdict
from collections.abc import Callable

import torch
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from merge_rl.config import BestBy, Config, ConfigError, TrainingError
from merge_rl.envs import MergeEnv
from merge_rl.envs.sumo_session import SumoError
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import UNSCORED, VALIDATION_RETURNS, learner_checkpoint, save_checkpoint
from merge_rl.training.collection import batches, check_sumo_extra_args
from merge_rl.training.diagnostics import EpisodeTracker, batch_stats, traffic_stats
from merge_rl.training.heldout import evaluate_greedy, probe_states, score_checkpoint
from merge_rl.training.logs import log_iteration, open_run, save_learning_curve
from merge_rl.training.probe import merge_probe
from merge_rl.training.resume import restore, run_folder, start_from
from merge_rl.training.update import make_buffer, make_optimiser, update


def train(cfg: Config, env_fn: Callable[[], EnvBase] | None = None) -> dict:
    """Run the training of ``cfg`` (a finished config: see the module docstring); returns
    ``{"run_dir", "final", "history"}`` (the last iteration's record and ``{key: [value per
    iteration]}`` of this call's iterations).

    ``env_fn``: a factory of the env to train on instead of SUMO's ``MergeEnv`` (see the module
    docstring); ``cfg.env`` is then unused. With ``cfg.resume`` the learner, the counters and the
    wall-clock go on from the run's latest checkpoint.
    """
    if not isinstance(cfg, Config):
        raise TypeError("train takes a finished Config: merge_rl.training.resume.finished_config(cfg, overrides)")
    # -- setup: refuse what cannot run, before anything is written into the run folder
    run_dir = run_folder(cfg)
    validating = cfg.logger.best_by == BestBy.validation
    if validating and env_fn is not None:
        raise ConfigError(
            "logger.best_by=validation scores checkpoints on SUMO's MergeEnv; "
            "with another env (env_fn) use logger.best_by=episode_reward"
        )
    if env_fn is None:
        check_sumo_extra_args(cfg.env)
    # One thread while the SUMO workers run (on 2 shared cores intra-op threads then cost more than
    # they give); `learner_threads` while optimising, when the workers wait for the next batch.
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    c, a = cfg.collector, cfg.algo

    # -- the learner, its checkpoint (restored on resume), the run folder and its logger
    actor, loss = build_learner(cfg, env_fn() if env_fn else MergeEnv(cfg.env))  # specs only: no SUMO starts
    optimiser, scheduler = make_optimiser(loss, a, n_iterations=max(1, c.total_frames // c.frames_per_batch))
    counters = {"iteration": 0, "frames": 0}
    checkpoint, rotation = learner_checkpoint(cfg, run_dir, loss, optimiser, scheduler)
    trained_s = restore(cfg, run_dir, checkpoint, counters) if cfg.resume else 0.0
    if cfg.init:
        start_from(cfg, checkpoint)
    logger = open_run(run_dir, cfg)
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
        for batch in stream:  # -- collect
            collect_s = time.perf_counter() - t_collect

            # -- update
            t0 = time.perf_counter()
            record = update(loss, optimiser, buffer, batch, actor, a, cfg.learner_threads)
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

            # -- measure: the batch, its finished episodes, the probe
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

            # -- held-out: greedy evaluation; the score of the checkpoint about to be written
            if env_fn is None and cfg.logger.eval_every and counters["iteration"] % cfg.logger.eval_every == 0:
                record.update(evaluate_greedy(actor, cfg))
            last = counters["frames"] + c.frames_per_batch > c.total_frames
            save = counters["iteration"] % cfg.logger.checkpoint_every == 0 or last
            per_seed = None
            if save and validating:
                t0 = time.perf_counter()
                scored = score_checkpoint(actor, cfg)
                per_seed = scored.pop(VALIDATION_RETURNS)
                record.update(scored, validate_s=time.perf_counter() - t0)
                score = record["validation_return"]

            # -- log, checkpoint
            record["wall_s"] = time.perf_counter() - start
            log_iteration(logger, bar, history, record, counters, batch.numel())
            if save:
                save_checkpoint(
                    rotation,
                    checkpoint,
                    counters,
                    wall_s=record["wall_s"],
                    score=score,
                    best_by=cfg.logger.best_by,
                    validation_returns=per_seed,
                )
            t_collect = time.perf_counter()
    except KeyboardInterrupt:  # SIGINT / SIGTERM: keep what was trained, then stop
        # not validated (a stop must be quick): never the best under best_by=validation, still the latest
        wall_s, stop_score = time.perf_counter() - start, UNSCORED if validating else score or 0.0
        save_checkpoint(rotation, checkpoint, counters, wall_s=wall_s, score=stop_score, best_by=cfg.logger.best_by)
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
    save_learning_curve(run_dir)
    return {"run_dir": str(run_dir), "final": record, "history": dict(history)}


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")
