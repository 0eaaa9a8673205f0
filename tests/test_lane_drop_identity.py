"""On the lane-drop road, reading the geometry from the :class:`~merge_rl.scenario.road.Road` changes
nothing: the evaluation rows (every column) and the smoke-training scalars equal the reference
recorded by the code that hard-wired that road (``tests/data/lane_drop_reference.json``: every
policy at seeds 1000-1001, medium and high demand; single-worker smoke runs, 480 steps)."""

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


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_smoke_training_scalars_equal_the_reference(scenario, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            *SCENARIOS[scenario],
            "collector.workers=1",
            "collector.total_frames=480",
            f"run_dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    reference = REFERENCE["smoke"][scenario]
    for name, text in reference.items():
        got = _rows((tmp_path / "scalars" / f"{name}.csv").read_text())
        want = _rows(text)
        assert [s for s, _ in got] == [s for s, _ in want], name
        for (_, a), (_, b) in zip(got, want):  # equal here; the tolerance absorbs another CPU's float rounding
            assert math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-7) or (math.isnan(a) and math.isnan(b)), (name, a, b)
