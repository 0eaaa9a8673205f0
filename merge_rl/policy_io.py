"""Load a trained actor from a checkpoint for evaluation and deployment."""
from __future__ import annotations

from pathlib import Path

from tensordict.nn import InteractionType, ProbabilisticTensorDictModule
from torchrl.checkpoint import Checkpoint, CheckpointRotation

from merge_rl.config import ConfigError, to_config
from merge_rl.envs import MergeEnv

CHECKPOINTS = "checkpoints"


def resolve_checkpoint(path: str | Path, which: str = "best", field: str = "checkpoint") -> Path:
    """A checkpoint path from a checkpoint, a run folder or its ``checkpoints/`` folder.

    ``which``: ``"best"`` (highest episode reward, the default) or ``"latest"``; ``field`` names
    the option in the error message when nothing is found.
    """
    path = Path(path)
    if Checkpoint.is_checkpoint(path):
        return path
    folder = path / CHECKPOINTS if (path / CHECKPOINTS).is_dir() else path
    if not folder.is_dir():  # a file that is not a checkpoint (torchrl would raise NotADirectoryError)
        raise ConfigError(f"{field}: {str(path)!r} is neither a checkpoint nor a folder holding checkpoints")
    rotation = CheckpointRotation(folder, keep_last=1, keep_best=("episode_reward", "max"))
    found = rotation.best() if which == "best" else rotation.latest()
    found = found or rotation.latest()
    if found is None:
        raise ConfigError(f"{field}: no checkpoint found at {str(path)!r}")
    return found


def load_policy(path: str | Path, *, greedy: bool = True, which: str = "best"):
    """The trained actor of ``path`` (checkpoint or run folder) as a TensorDict module.

    It reads the env's ``("agents", ...)`` observation keys and writes ``("agents","action")``;
    greedy (argmax) by default, sampling with ``greedy=False`` (an explicit
    ``set_exploration_type`` context, as collectors set, takes precedence). The model is rebuilt from the
    config stored in the checkpoint, so no config needs to be passed.
    """
    from omegaconf import OmegaConf

    from merge_rl.config import Config
    from merge_rl.train import build_learner

    ckpt_path = resolve_checkpoint(path, which)
    stored = Checkpoint(config=None).load(ckpt_path, components=["config"]).values.get("config")
    if not isinstance(stored, dict):
        raise ConfigError(f"checkpoint {str(ckpt_path)!r} holds no merge-rl config (older format?)")
    try:
        cfg = to_config(OmegaConf.merge(OmegaConf.structured(Config), stored))
    except Exception as exc:  # noqa: BLE001 - any schema mismatch means another format
        raise ConfigError(f"checkpoint {str(ckpt_path)!r} was written by an incompatible config: {exc}") from exc
    actor, loss = build_learner(cfg, MergeEnv(cfg.env))
    result = Checkpoint(loss=loss).load(ckpt_path, components=["loss"], strict="error")
    if "loss" not in result.loaded:
        raise ConfigError(f"checkpoint {str(ckpt_path)!r}: weights do not fit this model: {result.incompatible}")
    actor.eval()
    mode = InteractionType.DETERMINISTIC if greedy else InteractionType.RANDOM
    for m in actor.modules():  # the distribution module decides when no exploration context is set
        if isinstance(m, ProbabilisticTensorDictModule):
            m.default_interaction_type = mode
    return actor
