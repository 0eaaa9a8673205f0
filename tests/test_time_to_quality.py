"""benchmarks/time_to_quality.py's plumbing on a tiny budget (the benchmark itself is not run in CI)."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def benchmark():
    """``benchmarks/time_to_quality.py`` as a module (the scripts are no package)."""
    spec = importlib.util.spec_from_file_location("ttq", ROOT / "benchmarks" / "time_to_quality.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_time_to_quality_trains_in_chunks_scores_each_and_writes_csv_and_plot(tmp_path, capsys):
    benchmark().main(
        [
            "--overrides",
            "experiment=smoke",
            "collector.total_frames=480",
            "--eval-overrides",
            "env.episode_s=90",
            "--chunk",
            "1",
            "--seeds",
            "900",
            "--demand",
            "medium",
            "--rules",
            "always_merge",
            "keep_lane",
            "--ratio",
            "0.01",
            "--out",
            str(tmp_path),
        ]
    )
    rows = list(csv.DictReader(open(tmp_path / "time_to_quality.csv")))
    assert [int(r["frames"]) for r in rows] == [240, 480]  # two chunks of one iteration, resumed
    assert all(float(r["trained_medium"]) > 0 and float(r["best_rule_medium"]) > 0 for r in rows)
    assert all(r["policy"] == "trained" for r in rows)  # greedy: the smoke preset is the paper's binary task
    assert (tmp_path / "time_to_quality.png").is_file()
    assert "bar not met" in capsys.readouterr().out  # a ratio of 0.01 cannot be met


@pytest.mark.slow
def test_time_to_quality_decisive_times_one_run_and_scores_its_policy_on_held_out_probes(tmp_path, capsys):
    benchmark().main(
        [
            "--bar",
            "decisive",
            "--overrides",
            "experiment=smoke",
            "collector.total_frames=480",
            "--seeds",
            "1000",
            "--demand",
            "medium",
            "--out",
            str(tmp_path),
        ]
    )
    rows = list(csv.DictReader(open(tmp_path / "time_to_quality.csv")))
    assert [int(r["frames"]) for r in rows] == [240, 480]  # the run's own scalars, one row per iteration
    assert all(0 < float(r["probe_p_merge"]) < 1 for r in rows)
    verdict = json.loads((tmp_path / "verdict.json").read_text())
    assert verdict["frames"] == 480 and verdict["command_s"] >= verdict["train_wall_s"] > 0
    held_out = verdict["held_out"]["medium"]
    assert held_out["probe_decisions"] > 0 and 0 < held_out["probe_p_merge"] < 1
    assert verdict["decisive"] is False  # two smoke iterations are far from decisive
    assert (tmp_path / "time_to_quality.png").is_file()
