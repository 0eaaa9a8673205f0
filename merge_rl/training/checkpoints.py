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
import os
from pathlib import Path

from omegaconf import OmegaConf
from torchrl.checkpoint import Checkpoint, CheckpointRotation

from merge_rl.config import CollectorConfig, Config, ConfigError, LoggerConfig, to_config
from merge_rl.objectives.registry import ALGORITHMS, algorithm

CHECKPOINTS = "checkpoints"  # the checkpoint folder of a run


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
        schema = OmegaConf.merge(OmegaConf.structured(Config), {"algo": OmegaConf.structured(cls)})
        return to_config(OmegaConf.merge(schema, stored))
    except Exception as exc:  # noqa: BLE001 - any schema mismatch means another format
        raise ConfigError(f"checkpoint {str(path)!r} was written by an incompatible config: {exc}") from exc
