"""A training run's folder read back: its ``scalars/*.csv`` (TorchRL's CSV logger: one ``step,value``
line per logged iteration, x = environment steps), its checkpoints' step counts, and the evaluation's
``results.csv`` rows. The one reader of the analyses (``experiments/``, ``benchmarks/``)."""

from __future__ import annotations

import csv
import math
import statistics
from pathlib import Path


def _rows(f: Path) -> list[tuple[float, float]]:
    return [tuple(map(float, line.split(","))) for line in f.read_text().split()]


def scalar(run: str | Path, name: str) -> list[tuple[float, float]]:
    """``(step, value)`` rows of ``scalars/<name>.csv`` in logging order (empty when the run has none)."""
    f = Path(run) / "scalars" / f"{name}.csv"
    return _rows(f) if f.is_file() else []


def read_scalars(run: str | Path) -> dict[str, list[tuple[float, float]]]:
    """Every scalar of the run: ``{name: [(step, value), ...]}``, ``name`` the CSV's path under
    ``scalars/`` without ``.csv`` (``{}`` when the run has no ``scalars/``)."""
    folder = Path(run) / "scalars"
    if not folder.is_dir():
        return {}
    return {f.relative_to(folder).with_suffix("").as_posix(): _rows(f) for f in sorted(folder.rglob("*.csv"))}


def values(run: str | Path, name: str) -> list[float]:
    """The values of :func:`scalar` without their steps."""
    return [v for _, v in scalar(run, name)]


def phase_median(run: str | Path, name: str) -> float:
    """Median of a per-iteration timing (``collect_s``, ``optimise_s``) without the first iteration,
    which starts the workers; NaN when nothing is left."""
    rest = values(run, name)[1:]
    return statistics.median(rest) if rest else math.nan


def checkpoint_frames(checkpoint: str | Path) -> int:
    """The environment steps a checkpoint was written at (its manifest's ``counters.frames``; 0 if absent)."""
    from torchrl.checkpoint import Checkpoint

    return ((Checkpoint.manifest(checkpoint).get("metadata") or {}).get("counters") or {}).get("frames", 0)


def checkpoints(run: str | Path) -> list[tuple[int, Path]]:
    """``(frames, path)`` of every checkpoint under the run's ``checkpoints/``, in training order."""
    folder = Path(run) / "checkpoints"
    return sorted((checkpoint_frames(p), p) for p in folder.iterdir()) if folder.is_dir() else []


def latest_frames(run: str | Path) -> int:
    """The step count of the run's latest checkpoint (0 when it has none)."""
    return max((frames for frames, _ in checkpoints(run)), default=0)


def read_results(paths) -> list[dict]:
    """The rows of ``python -m merge_rl.evaluate``'s ``results.csv`` files, one dict of strings each."""
    rows: list[dict] = []
    for path in paths:
        with Path(path).open() as f:
            rows.extend(csv.DictReader(f))
    return rows
