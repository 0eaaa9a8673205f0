"""Train MA-POCA (or the MAPPO / IPPO ablations) on the SUMO merge scenario.

    python -m merge_rl.train                       # default config (conf/config.yaml)
    python -m merge_rl.train experiment=smoke      # a few real iterations, CI-sized
    python -m merge_rl.train algo=mappo seed=3 collector.workers=2
    python -m merge_rl.train collector=ray collector.workers=8   # Ray remote collectors
    python -m merge_rl.train resume=runs/2026-12-12_12-00-00

One loop with fixed phases (CleanRL's shape, TorchRL's pieces): collect a batch with
``Collector`` / ``MultiSyncCollector`` / ``RayCollector`` (:mod:`merge_rl.collection`; one SUMO
per worker process) -> ``loss.compute_targets``
on the ``[W, T]`` batch -> flatten into the on-policy ``ReplayBuffer`` -> epochs of minibatches
(:func:`merge_rl.learn.optimise`) -> push weights to the workers -> log, checkpoint.

The run folder holds ``config.yaml`` (resolved), ``scalars/*.csv`` (TorchRL's CSV logger, one file
per metric, x = environment steps), ``checkpoints/`` (``torchrl.checkpoint``: atomic writes,
rotation, best-so-far by episode reward; fsynced by :mod:`merge_rl.checkpointing`) and ``learning_curve.png``.
"""
from __future__ import annotations

import dataclasses
import json
import signal
import sys
import time
import types
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import get_logger

from merge_rl.checkpointing import DurableCheckpoint
from merge_rl.cli import app
from merge_rl.collection import batches
from merge_rl.config import Backend, Config, ConfigError, TrainingError, compose
from merge_rl.envs import MergeEnv, metrics_dict
from merge_rl.envs import reward as reward_terms
from merge_rl.envs.summary import episode_summary
from merge_rl.envs.sumo_session import SumoError
from merge_rl.learn import batch_stats, env_dims, make_buffer, make_loss, optimise, policy_kl, target_stats
from merge_rl.models import make_actor
from merge_rl.policy_io import CHECKPOINTS, resolve_checkpoint



def build_learner(cfg: Config, env: MergeEnv):
    """``(actor, loss)`` for ``cfg.algo`` sized from the env's specs."""
    d = env_dims(env)
    actor = make_actor(d["ego_dim"], d["neighbour_dim"], cfg.model.hidden, cfg.model.heads, d["n_actions"])
    a = cfg.algo
    kwargs = dict(clip_epsilon=a.clip_epsilon, entropy_coeff=a.entropy_coeff, critic_coeff=a.critic_coeff,
                  gamma=a.gamma, lmbda=a.lmbda, clip_value=a.clip_value, group_reward=a.group_reward,
                  reward_scale=a.effective_reward_scale)
    if a.name.value == "poca":
        kwargs["baseline_coeff"] = a.baseline_coeff
    loss = make_loss(a.name.value, actor, ego_dim=d["ego_dim"], neighbour_dim=d["neighbour_dim"],
                     n_actions=d["n_actions"], hidden=cfg.model.hidden, heads=cfg.model.heads, **kwargs)
    return actor, loss


class EpisodeTracker:
    """Sums the team reward of each worker's running episode across batches; returns finished ones."""

    def __init__(self) -> None:
        self.running: torch.Tensor | None = None

    def update(self, batch: TensorDictBase) -> list[float]:
        mask = batch.get(("agents", "mask"))
        reward = torch.where(mask, batch.get(("next", "agents", "reward")).squeeze(-1), 0.0)
        team = reward.sum(-1) / mask.sum(-1).clamp_min(1)  # [*W, T] mean over active agents
        done = batch.get(("next", "done")).squeeze(-1)
        team, done = team.reshape(-1, team.shape[-1]), done.reshape(-1, done.shape[-1])
        if self.running is None:
            self.running = torch.zeros(team.shape[0])
        finished = []
        for t in range(team.shape[-1]):
            self.running += team[:, t]
            for w in torch.nonzero(done[:, t]).flatten().tolist():
                finished.append(float(self.running[w]))
                self.running[w] = 0.0
        return finished


def traffic_stats(batch: TensorDictBase) -> dict[str, float]:
    m = metrics_dict(batch.get(("next", "metrics")))
    merges, failures = float(m["merges"].sum()), float(m["merge_failures"].sum())
    agent_steps = max(float(batch.get(("agents", "mask")).sum()), 1.0)
    terms = {f"reward_{t}": float(m[f"reward_{t}"].sum()) / agent_steps for t in reward_terms.TERMS}
    return dict(merge_rate=merges / max(merges + failures, 1.0), collisions=float(m["collisions"].sum()),
                emergency_brakes=float(m["emergency_brakes"].sum()), overflow=float(m["overflow"].sum()),
                mean_speed=float(m["mean_speed"].mean()), **terms)  # reward_<term>: per agent-step


@torch.no_grad()
def evaluate_greedy(actor, cfg: Config) -> dict[str, float]:
    """Mean episode metrics of the greedy ``actor`` on ``cfg.logger.eval_seeds`` (held out).

    TraCI when the collector runs in this process (it holds the one libsumo), libsumo otherwise.
    """
    in_process = cfg.collector.backend == "local" and cfg.collector.workers == 1
    backend = Backend.traci if in_process else Backend.libsumo
    env = MergeEnv(dataclasses.replace(cfg.env, backend=backend))
    rows = []
    try:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for seed in cfg.logger.eval_seeds:
                env.set_seed(seed)
                r = env.rollout(10**7, actor, break_when_any_done=True)
                rows.append(episode_summary(r.get(("next", "metrics")), cfg.env.episode_s))
    finally:
        env.close()
    return {f"eval_{k}": sum(row[k] for row in rows) / len(rows) for k in rows[0]} if rows else {}


def _run_dir(cfg: Config) -> Path:
    if cfg.resume:
        path = Path(cfg.resume)
        if not path.exists():
            raise ConfigError(f"resume must be a run folder or checkpoint, got {cfg.resume!r} (not found)")
        return path.parent.parent if Checkpoint.is_checkpoint(path) else path
    if cfg.run_dir:
        return Path(cfg.run_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not inside a Hydra app (notebooks, tests)
        return Path("runs") / time.strftime("%Y-%m-%d_%H-%M-%S")


def _check_resumable(cfg: Config) -> None:
    """Refuse to resume a checkpoint whose weights were shaped by another model or algo (else a torch shape error)."""
    path = resolve_checkpoint(cfg.resume, "latest", field="resume")  # ConfigError if there is none
    stored = Checkpoint(config=None).load(path, components=["config"], strict="ignore").values.get("config")
    if not isinstance(stored, dict):
        raise ConfigError(f"resume: checkpoint {str(path)!r} holds no merge-rl config (older format?)")
    ours = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    diff = [f"{group}.{key}={stored.get(group, {}).get(key)!r} (this run: {ours[group][key]!r})"
            for group, keys in (("model", list(ours["model"])), ("algo", ["name"]))
            for key in keys if stored.get(group, {}).get(key) != ours[group][key]]
    if diff:
        raise ConfigError(f"resume: checkpoint {str(path)!r} was trained with {', '.join(diff)}; "
                          "resume with the same model and algo")


def _truncate_scalars(run_dir: Path, frames: int) -> None:
    """Drop log rows written after the checkpoint we resume from, so no iteration is logged twice."""
    for f in (run_dir / "scalars").rglob("*.csv"):
        rows = [r for r in f.read_text().splitlines() if r and int(float(r.split(",")[0])) <= frames]
        f.write_text("".join(r + "\n" for r in rows))


def train(cfg: Config) -> dict:
    """Run the training of ``cfg``; returns ``{"run_dir", "final"}`` (last iteration's metrics)."""
    run_dir = _run_dir(cfg)
    if cfg.resume:
        _check_resumable(cfg)  # before anything is written into the run folder
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))
    # One thread: the tensors are small, and on 2 cores shared with the SUMO workers intra-op
    # threads cost more than they give (measured: an optimisation epoch 6.5x slower with 2).
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    c, a = cfg.collector, cfg.algo
    n_iters = max(1, c.total_frames // c.frames_per_batch)

    actor, loss = build_learner(cfg, MergeEnv(cfg.env))  # specs only: no SUMO starts here
    optimiser = torch.optim.Adam(loss.parameters(), lr=a.lr)
    schedule = (lambda i: max(0.0, 1.0 - i / n_iters)) if a.lr_schedule == "linear" else (lambda i: 1.0)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, schedule)
    counters = {"iteration": 0, "frames": 0}
    checkpoint = DurableCheckpoint(loss=loss, optimiser=optimiser, scheduler=scheduler, rng=GlobalRNGState(),
                            config=json.loads(json.dumps(dataclasses.asdict(cfg), default=str)))
    rotation = CheckpointRotation(run_dir / CHECKPOINTS, keep_last=cfg.logger.keep_checkpoints,
                                  keep_best=("episode_reward", "max"))
    if cfg.resume:
        path = resolve_checkpoint(cfg.resume, "latest", field="resume")
        checkpoint.load(path, components=["loss", "optimiser", "scheduler", "rng"])
        counters.update(Checkpoint.manifest(path)["metadata"]["counters"])
        _truncate_scalars(run_dir, counters["frames"])

    logger = get_logger(cfg.logger.backend, logger_name=str(run_dir.parent), experiment_name=run_dir.name,
                        **({"wandb_kwargs": {"offline": True}} if cfg.logger.backend == "wandb" else {}))
    remaining = c.total_frames - counters["frames"]
    if remaining < c.frames_per_batch:
        print(f"nothing to do: {counters['frames']} of {c.total_frames} frames already trained")
        return {"run_dir": str(run_dir), "final": {}}
    buffer = make_buffer(c.frames_per_batch, a.minibatch_size)
    episodes, score, record, faulty = EpisodeTracker(), None, {}, 0
    steps_per_episode = cfg.env.episode_s / cfg.env.action_interval_s

    from tqdm.auto import tqdm

    bar = tqdm(total=c.total_frames, initial=counters["frames"], unit="step", dynamic_ncols=True)
    t_collect = time.perf_counter()
    stream = batches(cfg, actor, counters, on_restart=lambda msg: tqdm.write(f"warning: {msg}", file=sys.stderr))
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        for batch in stream:
            collect_s = time.perf_counter() - t_collect
            t0 = time.perf_counter()
            loss.compute_targets(batch)
            buffer.empty()
            buffer.extend(batch.reshape(-1))
            targets = target_stats(batch)
            record = optimise(loss, optimiser, buffer, epochs=a.epochs, minibatch_size=a.minibatch_size,
                              max_grad_norm=a.max_grad_norm)
            record.update(targets, policy_kl=policy_kl(actor, batch))
            faulty = faulty + 1 if record["skipped_steps"] > 0 else 0
            if faulty >= a.max_faulty_iterations:  # repeated numerical faults: stop, keep the last good state
                raise TrainingError(
                    f"non-finite loss or gradient in {faulty} consecutive iterations (iteration "
                    f"{counters['iteration'] + 1}); stopped. Last good checkpoint: {rotation.latest()}; "
                    "lower algo.lr or check the rewards")
            scheduler.step()
            counters["iteration"] += 1
            counters["frames"] += batch.numel()
            finished = episodes.update(batch)
            record.update(batch_stats(batch), **traffic_stats(batch), collect_s=collect_s,
                          optimise_s=time.perf_counter() - t0, lr=scheduler.get_last_lr()[0])
            if finished:
                record["episode_reward"] = sum(finished) / len(finished)
            # best-checkpoint score: the latest finished episodes (an estimate before the first one)
            score = record.get("episode_reward", score if score is not None
                               else record["team_reward"] * steps_per_episode)
            if cfg.logger.eval_every and counters["iteration"] % cfg.logger.eval_every == 0:
                record.update(evaluate_greedy(actor, cfg))
            for key, value in record.items():
                logger.log_scalar(key, value, step=counters["frames"])
            bar.update(batch.numel())
            bar.set_postfix(it=counters["iteration"], reward=f"{record.get('episode_reward', float('nan')):.2f}",
                            merge=f"{record['merge_rate']:.2f}", H=f"{record.get('entropy', float('nan')):.3f}",
                            ev=f"{record.get('explained_variance', float('nan')):.2f}")
            last = counters["frames"] + c.frames_per_batch > c.total_frames
            if counters["iteration"] % cfg.logger.checkpoint_every == 0 or last:
                rotation.save(checkpoint, step=counters["frames"],
                              metadata={"counters": dict(counters), "episode_reward": score})
            t_collect = time.perf_counter()
    except KeyboardInterrupt:  # SIGINT / SIGTERM: keep what was trained, then stop
        rotation.save(checkpoint, step=counters["frames"],
                      metadata={"counters": dict(counters), "episode_reward": score or 0.0})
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
    return {"run_dir": str(run_dir), "final": record}


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def _save_learning_curve(run_dir: Path) -> None:
    from merge_rl.plotting import learning_curve

    f = run_dir / "scalars" / "episode_reward.csv"
    if not f.is_file():
        return
    rows = [tuple(map(float, r.split(","))) for r in f.read_text().splitlines() if r]
    fig = learning_curve({"train": ([r[0] for r in rows], [r[1] for r in rows])}, title=run_dir.name)
    fig.savefig(run_dir / "learning_curve.png", dpi=120)


class _CallableModule(types.ModuleType):
    """``merge_rl.train(overrides)`` works whether or not this submodule has been imported
    (importing it rebinds the package attribute ``merge_rl.train`` to the module)."""

    def __call__(self, overrides: list[str] | Config | None = None) -> dict:
        return train(overrides if isinstance(overrides, Config) else compose(overrides))


sys.modules[__name__].__class__ = _CallableModule


main = app(train)

if __name__ == "__main__":
    main()
