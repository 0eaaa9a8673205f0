"""The log phase: the run folder's ``config.yaml``, every iteration's scalars (TorchRL's logger,
x = environment steps; ``scalars/*.csv`` by default), the progress bar and ``learning_curve.png``."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf
from torchrl.record.loggers import get_logger

from merge_rl.config import Config, LoggerBackend
from merge_rl.training.curves import learning_curve


def open_run(run_dir: Path, cfg: Config):
    """``run_dir`` with the resolved ``config.yaml`` written into it; the logger of
    ``logger.backend`` writing there (wandb: offline)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))
    backend = LoggerBackend(cfg.logger.backend).value
    return get_logger(
        backend,
        logger_name=str(run_dir.parent),
        experiment_name=run_dir.name,
        **({"wandb_kwargs": {"offline": True}} if backend == "wandb" else {}),
    )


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


def save_learning_curve(run_dir: Path) -> None:
    """``learning_curve.png``: training's episode reward over the run's steps."""
    f = run_dir / "scalars" / "episode_reward.csv"
    if not f.is_file():
        return
    rows = [tuple(map(float, r.split(","))) for r in f.read_text().splitlines() if r]
    fig = learning_curve({"train": ([r[0] for r in rows], [r[1] for r in rows])}, title=run_dir.name)
    fig.savefig(run_dir / "learning_curve.png", dpi=120)
