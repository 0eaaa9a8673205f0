"""Resuming a run: the config it trains with, worked out before :func:`merge_rl.training.loop.train`
(by both entries, ``python -m merge_rl.train`` and ``merge_rl.train([...])``), and its learner's
state, loaded by the loop.

    python -m merge_rl.train resume=runs/2026-12-12_12-00-00    # its stored config, to its own total_frames
    python -m merge_rl.train resume=runs/2026-12-12_12-00-00 collector.total_frames=400000   # extended

:func:`finished_config`: without ``resume`` the composed config, validated; with it, the config
stored in the run's latest checkpoint with the command line's overrides on top
(:func:`resumed_config`), validated as merged. :func:`restore` loads that checkpoint into the
learner and the counters, and drops the log rows written after it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.checkpoint import Checkpoint

from merge_rl.composition import compose
from merge_rl.config import CONF_DIR, Config, ConfigError, to_config
from merge_rl.training.checkpoints import as_config, checkpoint_config, resolve_checkpoint


def finished_config(cfg: Config | DictConfig, overrides: list[str] | None) -> Config:
    """The config a run trains with (what :func:`merge_rl.training.loop.train` takes): ``cfg``
    validated; with ``cfg.resume``, the run's stored config with the fields ``overrides`` set
    taken from ``cfg`` (:func:`resumed_config`), said in one line. ``cfg`` may be the composed, not
    yet validated config (the app's; ``compose(..., validate=False)``): a resumed run is validated
    as merged, so that ``resume=RUN collector.total_frames=N`` is checked against the run's own
    batch size, not the default's."""
    if not cfg.resume:
        return to_config(cfg)
    folder = run_folder(cfg)  # a resume path that is not there: refused before the checkpoint is looked for
    cfg, changed = resumed_config(cfg, overrides)
    print(f"resume: continuing {folder} with its stored config (overrides: {', '.join(changed) or 'none'})")
    return cfg


def app_overrides() -> list[str] | None:
    """The overrides of the Hydra app's command line; None outside an app."""
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else None


def run_folder(cfg: Config | DictConfig) -> Path:
    """The run folder: ``resume``'s (a run folder, or the run of a checkpoint), else ``run_dir``,
    else the Hydra app's output folder, else ``runs/<timestamp>``."""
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
    return as_config(_nested(merged), type(stored.algo)), changed


def restore(cfg: Config, run_dir: Path, checkpoint: Checkpoint, counters: dict) -> float:
    """Load the latest checkpoint of ``cfg.resume`` into the learner and ``counters``; the seconds
    of training it holds (0 for a checkpoint that does not record them)."""
    path = resolve_checkpoint(cfg.resume, "latest", field="resume")
    _load(checkpoint, path, ["loss", "optimiser", "scheduler", "rng"], "resume")
    metadata = Checkpoint.manifest(path)["metadata"]
    counters.update(metadata["counters"])
    _truncate_scalars(run_dir, counters["frames"])
    return float(metadata.get("wall_s", 0.0))


def start_from(cfg: Config, checkpoint: Checkpoint) -> Path:
    """Load the learned weights of ``cfg.init``'s chosen checkpoint into the learner (fine-tuning: the
    optimiser, schedule, counters and random state stay this run's own); returns the checkpoint."""
    path = resolve_checkpoint(cfg.init, "chosen", field="init")
    _load(checkpoint, path, ["loss"], "init")
    return path


def _load(checkpoint: Checkpoint, path: Path, components: list[str], field: str) -> None:
    try:
        checkpoint.load(path, components=components)
    except RuntimeError as exc:  # weights of another env's observation (e.g. a synthetic game's run)
        if "size mismatch" not in str(exc):
            raise
        first = next(line.strip() for line in str(exc).splitlines() if "size mismatch" in line)
        raise ConfigError(
            f"{field}: checkpoint {str(path)!r} holds weights of other shapes than this run's env and model ({first})"
        ) from None


def _truncate_scalars(run_dir: Path, frames: int) -> None:
    """Drop log rows written after the checkpoint we resume from, so no iteration is logged twice."""
    for f in (run_dir / "scalars").rglob("*.csv"):
        rows = [r for r in f.read_text().splitlines() if r and int(float(r.split(",")[0])) <= frames]
        f.write_text("".join(r + "\n" for r in rows))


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
