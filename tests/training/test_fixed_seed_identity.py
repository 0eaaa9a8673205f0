"""A fixed-seed training gives the numbers it gave before, bit for bit: every logged scalar (timings
aside) and the final checkpoint's weights and optimiser state of three iterations of the smoke
preset on the synthetic merge game (no SUMO: a few seconds), against the recorded
``data/fixed_seed_reference.json``.

Bit for bit on the machine (CPU, torch) that recorded it; elsewhere float rounding may differ, so
the scalars are compared to 1e-4 and the weights' hash is not. A change of the learner that moves
them on purpose is re-recorded with ``python tests/training/test_fixed_seed_identity.py --record``,
and says in its commit what moved.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import sys
from pathlib import Path

import pytest
import torch
from torchrl.checkpoint import Checkpoint

from merge_rl.composition import compose
from merge_rl.envs.synthetic import SyntheticMergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint
from merge_rl.training.loop import train

REFERENCE = Path(__file__).parent / "data" / "fixed_seed_reference.json"
OVERRIDES = ["experiment=smoke", "seed=7", "learner_threads=1", "collector.workers=1", "logger.eval_every=0"]
TIMINGS = {"collect_s", "optimise_s", "validate_s", "wall_s"}


def machine() -> str:
    """The CPU model and torch version: where the reference is bit-exact."""
    cpu = next((line.split(":", 1)[1].strip() for line in _cpuinfo() if line.startswith("model name")), "")
    return f"{platform.machine()} {cpu} torch {torch.__version__}"


def _cpuinfo() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []


def fingerprint(run_dir: Path) -> dict:
    """``{"scalars": {name: csv text}, "weights": sha256}`` of a run: the timings left out; every
    tensor of the latest checkpoint's loss and optimiser state dicts, in order, hashed."""
    scalars = {f.stem: f.read_text() for f in sorted((run_dir / "scalars").glob("*.csv")) if f.stem not in TIMINGS}
    path = resolve_checkpoint(run_dir, "latest")
    cfg = checkpoint_config(path)
    _, loss = build_learner(cfg, SyntheticMergeEnv())
    optimiser = torch.optim.Adam(loss.parameters())
    Checkpoint(loss=loss, optimiser=optimiser).load(path, components=["loss", "optimiser"])
    h = hashlib.sha256()
    for name, tensor in loss.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().contiguous().numpy().tobytes())
    for index, state in optimiser.state_dict()["state"].items():
        for key in sorted(state):
            h.update(f"{index}.{key}".encode())
            h.update(state[key].detach().contiguous().numpy().tobytes())
    return {"scalars": scalars, "weights": h.hexdigest()}


def run(run_dir: Path) -> dict:
    with torch.random.fork_rng():  # the other tests in this process keep their random state
        train(compose([*OVERRIDES, f"run_dir={run_dir}"]), env_fn=SyntheticMergeEnv)
    return fingerprint(run_dir)


def _rows(text: str) -> list[tuple[float, float]]:
    return [tuple(map(float, row.split(","))) for row in text.splitlines() if row]


def test_fixed_seed_training_gives_the_recorded_scalars_and_weights(tmp_path):
    reference = json.loads(REFERENCE.read_text())
    got = run(tmp_path / "run")
    assert sorted(got["scalars"]) == sorted(reference["scalars"])
    if machine() == reference["machine"]:
        for name, text in reference["scalars"].items():
            assert got["scalars"][name] == text, name
        assert got["weights"] == reference["weights"]
        return
    for name, text in reference["scalars"].items():  # another CPU's float rounding
        for (x, a), (y, b) in zip(_rows(got["scalars"][name]), _rows(text), strict=True):
            assert x == y and (math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-7) or math.isnan(a) and math.isnan(b)), name
    pytest.skip(f"weights compared bit for bit on {reference['machine']!r} only (this is {machine()!r})")


if __name__ == "__main__" and sys.argv[1:2] == ["--record"]:
    import tempfile

    # --record RUN_DIR: the fingerprint of a run already made with OVERRIDES (e.g. by an older checkout)
    with tempfile.TemporaryDirectory() as tmp:
        found = fingerprint(Path(sys.argv[2])) if sys.argv[2:] else run(Path(tmp) / "run")
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps({"machine": machine(), "overrides": OVERRIDES, **found}, indent=1) + "\n")
