"""merge_rl.report on hand-made run folders: grouping, seeds, intervals, curves, bad input."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from merge_rl.evaluation.stats import t975
from merge_rl.evaluation.report import ReportError, report


def _run(root, name, *, algo, seed, rewards, travel_time, lr=3e-4):
    run = root / name
    (run / "scalars").mkdir(parents=True)
    (run / "config.yaml").write_text(f"seed: {seed}\nrun_dir: {run}\nalgo:\n  name: {algo}\n  lr: {lr}\n")
    steps = [240 * (i + 1) for i in range(len(rewards))]
    (run / "scalars" / "episode_reward.csv").write_text("".join(f"{s},{r}\n" for s, r in zip(steps, rewards)))
    (run / "scalars" / "eval_mean_travel_time_s.csv").write_text(f"{steps[-1]},{travel_time}\n")
    return run


def test_runs_are_grouped_by_config_without_seed_with_t_intervals(tmp_path):
    _run(tmp_path, "0", algo="poca", seed=0, rewards=[1, 2, 3], travel_time=40.0)
    _run(tmp_path, "1", algo="poca", seed=1, rewards=[2, 3, 5], travel_time=42.0)
    _run(tmp_path, "2", algo="ippo", seed=0, rewards=[1, 1], travel_time=50.0)
    rows = {r["config"]: r for r in report(tmp_path)}
    assert set(rows) == {"algo.name=poca", "algo.name=ippo"}  # labelled by what differs; seed and run_dir ignored
    poca = rows["algo.name=poca"]
    assert poca["n"] == 2 and poca["seeds"] == "0 1"
    assert poca["episode_reward_mean"] == 4.0  # the last logged value of each run: 3 and 5
    assert poca["eval_mean_travel_time_s_mean"] == 41.0
    assert math.isclose(poca["eval_mean_travel_time_s_ci95"], t975(1) * math.sqrt(2) / math.sqrt(2))
    assert rows["algo.name=ippo"]["n"] == 1 and math.isnan(rows["algo.name=ippo"]["episode_reward_ci95"])
    assert math.isnan(poca["eval_merge_success_rate_mean"])  # never logged: reported as missing, not 0
    text = (tmp_path / "report.md").read_text()
    assert "| algo.name=poca | 2 | 0 1 | 4.000 ± " in text and "eval_merge_success_rate" not in text
    assert (tmp_path / "report.csv").read_text().startswith("config,n,seeds,")
    assert (tmp_path / "learning_curves.png").stat().st_size > 1000


def test_curves_of_unequal_length_are_cut_to_the_shortest_run(tmp_path):
    from merge_rl.evaluation.report import curves, group_runs, load_run

    runs = [load_run(_run(tmp_path, "a", algo="poca", seed=0, rewards=[1, 2, 3, 4], travel_time=1.0)),
            load_run(_run(tmp_path, "b", algo="poca", seed=1, rewards=[3, 4], travel_time=1.0))]
    (steps, values), = curves(group_runs(runs)).values()
    np.testing.assert_array_equal(steps, [240, 480])
    np.testing.assert_array_equal(values, [[1, 2], [3, 4]])


def test_a_single_config_is_labelled_all_runs_and_nested_folders_are_found(tmp_path):
    _run(tmp_path / "sweep_a", "0", algo="poca", seed=0, rewards=[1.0], travel_time=1.0)
    _run(tmp_path / "sweep_b", "0", algo="poca", seed=1, rewards=[2.0], travel_time=1.0)
    rows = report(tmp_path, out_dir=tmp_path / "out")
    assert [(r["config"], r["n"]) for r in rows] == [("all runs", 2)]
    assert (tmp_path / "out" / "report.md").is_file()


def test_no_runs_or_no_folder_is_one_line_and_exit_2(tmp_path):
    with pytest.raises(ReportError, match="no training runs under"):
        report(tmp_path)
    for root in (tmp_path, tmp_path / "missing"):
        proc = subprocess.run([sys.executable, "-m", "merge_rl.report", str(root)], capture_output=True, text=True)
        assert proc.returncode == 2 and proc.stderr.startswith("merge_rl: error: ") and "Traceback" not in proc.stderr
