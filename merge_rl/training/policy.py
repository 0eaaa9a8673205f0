"""Load a trained actor from a checkpoint for evaluation and deployment."""

from __future__ import annotations

from pathlib import Path

from tensordict.nn import InteractionType, ProbabilisticTensorDictModule
from torchrl.checkpoint import Checkpoint

from merge_rl.config import ConfigError
from merge_rl.envs import MergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint, stored_config


def load_policy(path: str | Path, *, greedy: bool = True, which: str = "chosen"):
    """The trained actor of ``path`` (checkpoint or run folder) as a TensorDict module.

    It reads the env's ``("agents", ...)`` observation keys and writes ``("agents","action")``;
    greedy (argmax) by default, sampling with ``greedy=False`` (an explicit
    ``set_exploration_type`` context, as collectors set, takes precedence). The model is rebuilt from the
    config stored in the checkpoint, so no config needs to be passed. ``which`` picks a run's
    checkpoint (:func:`~merge_rl.training.checkpoints.resolve_checkpoint`: ``"chosen"``, ``"best"``,
    ``"latest"``).
    """
    actor, _ = _trained(resolve_checkpoint(path, which))
    actor.eval()
    mode = InteractionType.DETERMINISTIC if greedy else InteractionType.RANDOM
    for m in actor.modules():  # the distribution module decides when no exploration context is set
        if isinstance(m, ProbabilisticTensorDictModule):
            m.default_interaction_type = mode
    return actor


def export_policy(path: str | Path, dst: str | Path, *, which: str = "chosen") -> Path:
    """Write ``path``'s checkpoint (:func:`load_policy`'s ``which``) to ``dst`` with only what a
    policy needs, the loss module (actor and critic) and the config it was trained with: no
    optimiser, scheduler or RNG state, about a third of the size (how ``pretrained/`` is stored); the
    checkpoint's metadata (its step counters, its scores) as they were.
    ``dst`` must not exist yet; :func:`load_policy` reads it as it reads the original."""
    dst = Path(dst)
    if dst.exists():
        raise ConfigError(f"export: {str(dst)!r} exists; remove it or choose another folder")
    ckpt_path = resolve_checkpoint(path, which)
    _, loss = _trained(ckpt_path)
    metadata = Checkpoint.manifest(ckpt_path).get("metadata") or {}  # its step counters and scores
    Checkpoint(loss=loss, config=stored_config(ckpt_path)).save(dst, metadata=metadata)
    return dst


def _trained(ckpt_path: Path):
    """``(actor, loss)`` rebuilt from the config stored in ``ckpt_path``, its trained weights loaded."""
    cfg = checkpoint_config(ckpt_path)
    actor, loss = build_learner(cfg, MergeEnv(cfg.env))
    result = Checkpoint(loss=loss).load(ckpt_path, components=["loss"], strict="error")
    if "loss" not in result.loaded:
        raise ConfigError(f"checkpoint {str(ckpt_path)!r}: weights do not fit this model: {result.incompatible}")
    return actor, loss
