"""On the lane-drop road, reading the geometry from the :class:`~merge_rl.scenario.road.Road` changes
nothing: the evaluation rows (every column) equal the reference recorded by the code that hard-wired
that road (``tests/data/lane_drop_reference.json``: every policy at seeds 1000-1001, medium and high
demand; the ``trained`` rows are those of the shipped checkpoint, re-recorded when it is replaced,
with every rule's row asserted unchanged; merge success and the vehicles standing at the stop line count
the whole standing queue and the vehicles waiting to enter a merging lane as not merged, and the
collisions are split by where SUMO saw them). The smoke-training scalars (single-worker smoke runs, 480 steps) equal the reference recorded
by the current learner: a change of the learner that moves them is re-recorded on purpose with
``python tests/test_lane_drop_identity.py --record-smoke``, and says in its commit what moved."""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from merge_rl.evaluation.evaluate import evaluate

REFERENCE = json.loads((Path(__file__).parent / "data" / "lane_drop_reference.json").read_text())
SCENARIOS = {"default": [], "cooperative": ["scenario=cooperative"]}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_evaluation_rows_equal_the_reference_on_every_column(scenario, tmp_path):
    rows = evaluate([*SCENARIOS[scenario], "seeds=[1000]", "demand=[high]", f"out_dir={tmp_path}"])
    reference = {(r["policy"], r["demand"], r["seed"]): r for r in REFERENCE["evaluation"][scenario]}
    assert {r["policy"] for r in rows} == {p for p, _, _ in reference}
    for row in rows:
        want = reference[(row["policy"], row["demand"], row["seed"])]
        assert row == want, row["policy"]


def _rows(text: str) -> list[tuple[float, float]]:
    return [(float(a), float(b)) for a, b in csv.reader(io.StringIO(text)) if a and a[0].isdigit()]


def smoke_run(scenario: str, run_dir: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            *SCENARIOS[scenario],
            "collector.workers=1",
            "collector.total_frames=480",
            "learner_threads=1",  # the update's float rounding depends on the thread count
            f"run_dir={run_dir}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_smoke_training_scalars_equal_the_reference(scenario, tmp_path):
    smoke_run(scenario, tmp_path)
    reference = REFERENCE["smoke"][scenario]
    for name, text in reference.items():
        got = _rows((tmp_path / "scalars" / f"{name}.csv").read_text())
        want = _rows(text)
        assert [s for s, _ in got] == [s for s, _ in want], name
        for (_, a), (_, b) in zip(got, want):  # equal here; the tolerance absorbs another CPU's float rounding
            assert math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-7) or (math.isnan(a) and math.isnan(b)), (name, a, b)


if __name__ == "__main__" and sys.argv[1:] == ["--record-smoke"]:
    import tempfile

    path = Path(__file__).parent / "data" / "lane_drop_reference.json"
    for scenario in SCENARIOS:
        with tempfile.TemporaryDirectory() as tmp:
            smoke_run(scenario, Path(tmp))
            names = REFERENCE["smoke"][scenario]
            REFERENCE["smoke"][scenario] = {n: (Path(tmp) / "scalars" / f"{n}.csv").read_text() for n in names}
    path.write_text(json.dumps(REFERENCE, indent=1) + "\n")
