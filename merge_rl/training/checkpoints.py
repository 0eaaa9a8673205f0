"""Checkpoints: TorchRL's atomic ``Checkpoint`` made durable, found in run folders, and the
config they hold read back (the one way every app loads a checkpoint's config).

``torchrl.checkpoint.Checkpoint`` writes every checkpoint into a hidden staging folder and renames
it into place, so a crash leaves either the old or the new checkpoint, never half of one; but it
does not fsync, so after a power cut or kernel crash the renamed folder may hold files whose data
never reached the disk. :class:`DurableCheckpoint` flushes every staged file and folder before
the rename and the parent folder after it (the rename itself).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

from omegaconf import OmegaConf
from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState

from merge_rl.config import BestBy, CollectorConfig, Config, ConfigError, LoggerConfig, to_config
from merge_rl.objectives.registry import ALGORITHMS, algorithm

CHECKPOINTS = "checkpoints"  # the checkpoint folder of a run
#: the metadata key of a checkpoint's score, by which ``best`` ranks: training's episode reward
#: under ``logger.best_by=episode_reward``, the validation return under ``best_by=validation``
#: (``scored_by`` says which). Named after the first, as every checkpoint written so far
#: (``pretrained/``) names it: they rank, load and score as they did.
SCORE = "episode_reward"
#: the score of a checkpoint written on a stop under ``logger.best_by=validation`` (the lowest
#: finite number: torchrl's rotation wants one, and it ranks below every validated checkpoint)
UNSCORED = -sys.float_info.max


def fsync_path(path: Path) -> None:
    """fsync one file or folder (a folder's fsync makes its entries, e.g. a rename, durable)."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """fsync every file under ``root``, then every folder bottom-up, ``root`` last."""
    root = Path(root)
    if root.is_file():
        fsync_path(root)
        return
    for folder, _, files in os.walk(root, topdown=False):
        for name in files:
            fsync_path(Path(folder) / name)
        fsync_path(Path(folder))


class DurableCheckpoint(Checkpoint):
    """A ``Checkpoint`` whose saves are on disk when ``save`` returns (see the module docstring)."""

    @staticmethod
    def _publish_path(source: Path, destination: Path) -> None:
        fsync_tree(source)  # the staged checkpoint's data, before it becomes visible
        Checkpoint._publish_path(source, destination)
        fsync_path(destination.parent)  # the rename


#: the per-seed validation returns a checkpoint's metadata holds under ``logger.best_by=validation``
VALIDATION_RETURNS = "validation_returns"
WHICH = ("chosen", "best", "latest")


def checkpoint_rotation(folder: Path, keep_last: int = 1) -> CheckpointRotation:
    """The checkpoints of ``folder``: ``latest``, and ``best`` by :data:`SCORE`."""
    return CheckpointRotation(folder, keep_last=keep_last, keep_best=(SCORE, "max"))


def learner_checkpoint(cfg: Config, run_dir: Path, loss, optimiser, scheduler) -> tuple[Checkpoint, CheckpointRotation]:
    """The checkpoint of a run's learner (the loss's weights, the optimiser, the lr schedule, torch's
    random state and ``cfg`` as stored) and the rotation of ``run_dir``'s checkpoints it is saved
    into (``logger.keep_checkpoints`` latest, and the best)."""
    checkpoint = DurableCheckpoint(
        loss=loss,
        optimiser=optimiser,
        scheduler=scheduler,
        rng=GlobalRNGState(),
        config=json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
    )
    return checkpoint, checkpoint_rotation(run_dir / CHECKPOINTS, keep_last=cfg.logger.keep_checkpoints)


def save_checkpoint(
    rotation: CheckpointRotation,
    checkpoint: Checkpoint,
    counters: dict,
    *,
    wall_s: float,
    score: float,
    best_by: BestBy,
    validation_returns: list[float] | None = None,
) -> None:
    """Save ``checkpoint`` as the one of ``counters["frames"]`` steps, with the metadata every
    checkpoint of a run holds (written here only): the counters, the training seconds, the score
    (:data:`SCORE`), what scored it (``logger.best_by``) and, when validated, the per-seed returns."""
    rotation.save(
        checkpoint,
        step=counters["frames"],
        metadata={
            "counters": dict(counters),
            "wall_s": wall_s,
            SCORE: score,
            "scored_by": BestBy(best_by).value,
            **({VALIDATION_RETURNS: validation_returns} if validation_returns else {}),
        },
    )


def choose_checkpoint(folder: Path, up_to: int | None = None) -> tuple[Path, str]:
    """``(checkpoint, why)``: the latest checkpoint of ``folder``, unless an earlier one scored
    better by a paired 95% t-interval of the per-seed returns that lies above zero (the seeds'
    traffic is the same for every checkpoint, so pairing removes it). Picked on some seeds, confirmed
    on others: the challenger is the best earlier checkpoint on the first half of the validation
    seeds, the interval is over the other half only, so that the best of many draws on the seeds it
    was picked on does not pass for a better policy (which favours early checkpoints).
    ``up_to``: among the checkpoints of at most that many steps only (what the run would have
    handed out had it stopped there; its first checkpoint if none is that early).

    Where checkpoints differ by noise alone the latest is kept: the policy a run ends with, not the
    luckiest draw. Without per-seed validation scores (``logger.best_by=episode_reward``: training's
    episodes meet other traffic at every checkpoint, so their scores cannot be paired) the latest.
    """
    from merge_rl.stats import mean_ci95  # scipy is imported lazily there

    found = checkpoint_rotation(folder)
    latest = found.latest()
    if latest is None:
        raise FileNotFoundError(folder)
    step = lambda p: Checkpoint.manifest(p).get("metadata", {}).get("counters", {}).get("frames", "?")  # noqa: E731
    checkpoints = found.checkpoints()
    if up_to is not None:
        by_step = sorted(checkpoints, key=step)
        checkpoints = [p for p in by_step if step(p) <= up_to] or by_step[:1]
        latest = checkpoints[-1]
    scores = {p: Checkpoint.manifest(p).get("metadata", {}).get(VALIDATION_RETURNS) for p in checkpoints}
    ours = scores.get(latest)
    if not ours:
        return latest, f"the latest (step {step(latest)}): its run holds no per-seed validation scores to compare"
    earlier = {p: s for p, s in scores.items() if p != latest and s and len(s) == len(ours)}
    if not earlier:
        return latest, f"the latest (step {step(latest)}): no earlier checkpoint scored on the same seeds"
    pick = len(ours) // 2  # the seeds a challenger is picked on; the rest confirm it
    if pick == 0:
        return latest, f"the latest (step {step(latest)}): one validation seed cannot both pick and confirm"
    best = max(earlier, key=lambda p: sum(earlier[p][:pick]))
    diff, half = mean_ci95(b - a for a, b in zip(ours[pick:], earlier[best][pick:]))
    interval = (
        f"return {diff:+.3g}, 95% CI ({diff - half:+.3g}, {diff + half:+.3g}) over {len(ours) - pick} validation"
        f" seeds other than the {pick} it was picked on"
    )
    if half == half and diff - half > 0:  # NaN half width (one seed) never switches
        return best, f"step {step(best)}, better than the latest (step {step(latest)}) by a paired {interval}"
    return latest, (
        f"the latest (step {step(latest)}): the best earlier one (step {step(best)}) is not better by a paired {interval}"
    )


def resolve_checkpoint(path: str | Path, which: str = "chosen", field: str = "checkpoint") -> Path:
    """A checkpoint path from a checkpoint, a run folder or its ``checkpoints/`` folder.

    ``which``: ``"chosen"`` (the default; :func:`choose_checkpoint`, with one line saying which and
    why), ``"best"`` (the highest score of ``logger.best_by``: noise where checkpoints differ by
    noise alone) or ``"latest"``; ``field`` names the option in the error message when nothing is
    found.
    """
    if which not in WHICH:
        raise ConfigError(f"which must be one of {WHICH}, got {which!r}")
    path = Path(path)
    if Checkpoint.is_checkpoint(path):
        return path
    folder = path / CHECKPOINTS if (path / CHECKPOINTS).is_dir() else path
    if not folder.is_dir():  # a file that is not a checkpoint (torchrl would raise NotADirectoryError)
        raise ConfigError(f"{field}: {str(path)!r} is neither a checkpoint nor a folder holding checkpoints")
    checkpoints = checkpoint_rotation(folder)
    if checkpoints.latest() is None:
        raise ConfigError(f"{field}: no checkpoint found at {str(path)!r}")
    if which == "chosen":
        found, why = choose_checkpoint(folder)
        print(f"{field}: {found} chosen, {why}")
        return found
    found = checkpoints.best() if which == "best" else checkpoints.latest()
    return found or checkpoints.latest()


def stored_config(path: Path) -> dict:
    """The raw config dict that training stored in checkpoint ``path``."""
    stored = Checkpoint(config=None).load(path, components=["config"], strict="ignore").values.get("config")
    if not isinstance(stored, dict):
        raise ConfigError(f"checkpoint {str(path)!r} holds no merge-rl config (older format?)")
    return stored


#: Config groups whose fields a checkpoint's policy does not depend on (where and how it was collected,
#: logged): one that this code no longer has is dropped when the checkpoint's config is read back,
#: so that removing a collector or logger option does not orphan the checkpoints written before.
LENIENT_GROUPS = {"collector": CollectorConfig, "logger": LoggerConfig}


def _known_fields(stored: dict, cls) -> dict:
    """The entries of ``stored`` that are fields of the dataclass ``cls``."""
    known = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in stored.items() if k in known}


#: env fields that described the lane-drop road before the road became its own group (``road``)
ROAD_FIELDS_IN_ENV = ("approach_length_m", "downstream_length_m", "net_file")


def _road_from_env(stored: dict) -> dict:
    """A stored config whose ``env`` holds the lane-drop road's lengths as its own fields: the same
    road as a ``road`` group (``road=lane_drop`` with those lengths), so its checkpoint loads."""
    env = stored.get("env")
    if not isinstance(env, dict) or env.get("road") is not None or not any(k in env for k in ROAD_FIELDS_IN_ENV):
        return stored
    env = dict(env)
    road = {"preset": "lane_drop", **{k: env.pop(k) for k in ROAD_FIELDS_IN_ENV if k in env}}
    if road.get("net_file") is None:
        road.pop("net_file", None)
    env["road"] = road
    return {**stored, "env": env, "road": dict(road)}


def _drivers_default(stored: dict) -> dict:
    """A stored config without ``drivers`` was trained among SUMO's Krauss defaults: ``drivers=krauss``."""
    env = stored.get("env")
    if "drivers" in stored or not isinstance(env, dict) or env.get("drivers") is not None:
        return stored
    krauss = {"name": "krauss", "car_follow_model": "Krauss", "params": {}}
    return {**stored, "env": {**env, "drivers": dict(krauss)}, "drivers": dict(krauss)}


def _observation_from_actions(stored: dict) -> dict:
    """A stored config without ``env.observation`` saw what its action set implied: the cooperative
    set the leader / follower view, the merge set the local one."""
    env = stored.get("env")
    if not isinstance(env, dict) or "observation" in env:
        return stored
    implied = "leader_follower" if env.get("actions") == "cooperative" else "local"
    return {**stored, "env": {**env, "observation": implied}}


def checkpoint_config(path: Path) -> Config:
    """The :class:`Config` a checkpoint was trained with, its ``algo`` as its algorithm's class.

    Fields that the schema no longer has (``algo`` fields of another algorithm, written when every
    algorithm shared one flat schema; the removed top-level ``policy``; options of the groups that
    shape neither the weights nor what the policy sees, :data:`LENIENT_GROUPS`) are dropped; an
    unknown ``env`` or ``model`` field is refused.
    """
    stored = _known_fields(_drivers_default(_observation_from_actions(_road_from_env(stored_config(path)))), Config)
    for group, cls in LENIENT_GROUPS.items():
        if isinstance(stored.get(group), dict):
            stored[group] = _known_fields(stored[group], cls)
    algo = dict(stored.get("algo") or {})
    name = algo.get("name", "poca")
    if name not in ALGORITHMS:
        raise ConfigError(
            f"checkpoint {str(path)!r} was trained with algo.name={name!r}, "
            f"not a registered algorithm ({sorted(ALGORITHMS)})"
        )
    cls = algorithm(name).config
    stored = {**stored, "algo": _known_fields(algo, cls)}
    try:
        return as_config(stored, cls)
    except Exception as exc:  # noqa: BLE001 - any schema mismatch means another format
        raise ConfigError(f"checkpoint {str(path)!r} was written by an incompatible config: {exc}") from exc


def as_config(tree: dict, algo_cls: type) -> Config:
    """A config tree (nested dicts of stored values) merged into the schema, its ``algo`` as
    ``algo_cls`` (the one schema merge of a stored or resumed config), validated."""
    return to_config(OmegaConf.merge(OmegaConf.structured(Config), {"algo": OmegaConf.structured(algo_cls)}, tree))
