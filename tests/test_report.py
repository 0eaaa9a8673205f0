"""merge_rl.report on hand-made run folders: grouping, seeds, intervals, curves, bad input; the
statistics behind the reports' intervals (merge_rl.stats)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from merge_rl.evaluation.report import ReportError, report
from merge_rl.stats import mean_ci95, paired_comparison, t975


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

    runs = [
        load_run(_run(tmp_path, "a", algo="poca", seed=0, rewards=[1, 2, 3, 4], travel_time=1.0)),
        load_run(_run(tmp_path, "b", algo="poca", seed=1, rewards=[3, 4], travel_time=1.0)),
    ]
    ((steps, values),) = curves(group_runs(runs)).values()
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


def test_t_quantiles_are_students():
    # to 3 decimals the printed table's values (df 9: 2.262, 30: 2.042), and the normal's 1.960 far out
    assert [round(t975(df), 3) for df in (1, 2, 9, 30, 120)] == [12.706, 4.303, 2.262, 2.042, 1.980]
    assert abs(t975(10**7) - 1.959964) < 1e-5 and math.isnan(t975(0))
    mean, half = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and math.isclose(half, t975(3) * math.sqrt(5 / 3) / 2)


def test_paired_comparison_with_the_best_rule_or_a_named_reference():
    def rows(policy, values, demand="high"):
        return [
            {"policy": policy, "demand": demand, "seed": str(s), "mean_delay_s": str(v)}
            for s, v in zip((1, 2, 3, 4), values)
        ]

    table = (
        rows("lc2013", [20.0, 18.0, 22.0])
        + rows("zipper", [21.0, 19.0, 23.0])
        + rows("trained_sampled", [16.0, 15.0, 18.0, 99.0])
        + rows("trained_greedy", [1.0, 1.0, 1.0])
        + rows("lc2013", [1.0, 1.0, 1.0], demand="low")
    )
    c = paired_comparison(table, "trained_sampled", demand="high")
    assert c["reference"] == "lc2013" and c["seeds"] == [1, 2, 3]  # seed 4: no rule has it; trained_* are no rule
    assert math.isclose(c["policy_mean"], 49 / 3) and c["reference_mean"] == 20.0
    assert math.isclose(c["ratio"], 49 / 60)
    diff = [-4.0, -3.0, -4.0]
    assert (c["diff_mean"], c["diff_half"]) == mean_ci95(diff)
    assert c["diff_ci95"] == (c["diff_mean"] - c["diff_half"], c["diff_mean"] + c["diff_half"])
    assert set(c["by_seed"]) == {"trained_sampled", "lc2013"}
    z = paired_comparison(table, "trained_sampled", demand="high", reference="zipper")
    assert z["reference"] == "zipper" and math.isclose(z["diff_mean"], -14 / 3)
    one = paired_comparison(rows("a", [3.0]) + rows("b", [2.0]), "a")  # no demand filter, one seed
    assert one["diff_mean"] == 1.0 and math.isnan(one["diff_half"]) and one["ratio"] == 1.5
    with pytest.raises(ValueError, match="no rows of 'nope'"):
        paired_comparison(table, "nope", demand="high")
    with pytest.raises(ValueError, match="shares seeds"):
        paired_comparison(table, "trained_sampled", demand="high", reference="missing")


def test_across_seeds_gives_rliables_iqm_and_probability_of_improvement_with_intervals():
    from merge_rl.stats import across_seeds

    # [runs, tasks]: x is better than y on every run and task; z equals y
    x = [[1.0, 2.0], [1.5, 2.5], [1.2, 2.2], [9.0, 9.0]]
    y = [[0.5, 1.0], [0.6, 1.2], [0.4, 0.9], [0.5, 1.1]]
    out = across_seeds({"x": x, "y": y, "z": y}, [("x", "y"), ("z", "y")], reps=200)
    point, lo, hi = out["iqm"]["x"]
    assert point == pytest.approx(2.05)  # the mean of the middle half of the 8 scores: 1.5, 2.0, 2.2, 2.5
    assert lo <= point <= hi
    assert out["improvement"]["x > y"] == (1.0, 1.0, 1.0)
    assert out["improvement"]["z > y"][0] == pytest.approx(0.5)  # ties count half
