"""Figures and interval statistics on hand-made inputs (no SUMO)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from merge_rl.evaluation.plotting import comparison_chart, learning_curve, time_space_diagram
from merge_rl.evaluation.summary import aggregate
from merge_rl.stats import mean_ci95, t975


def test_t_quantiles_match_the_printed_tables_and_tend_to_normal():
    for df, printed in ((1, 12.706), (9, 2.262), (30, 2.042), (35, 2.030), (45, 2.014), (10**6, 1.960)):
        assert t975(df) == pytest.approx(printed, abs=5e-4), df
    assert math.isnan(t975(0))


def test_mean_ci95_by_hand():
    mean, half = mean_ci95([1.0, 2.0, 3.0, 4.0])
    sd = math.sqrt(((1.5**2) * 2 + (0.5**2) * 2) / 3)
    assert mean == 2.5 and half == pytest.approx(t975(3) * sd / 2)
    assert mean_ci95([5.0])[0] == 5.0 and math.isnan(mean_ci95([5.0])[1])
    assert mean_ci95([2.0, 2.0]) == (2.0, 0.0)


def _rows():
    rows = []
    for policy, base in (("a", 10.0), ("b", 20.0)):
        for demand, extra in (("low", 0.0), ("high", 5.0)):
            for seed, noise in enumerate((-1.0, 0.0, 1.0)):
                rows.append(
                    {"policy": policy, "demand": demand, "seed": seed, "mean_travel_time_s": base + extra + noise}
                )
    return rows


def test_aggregate_groups_by_policy_and_demand():
    s = aggregate(_rows(), metrics=["mean_travel_time_s"])
    assert [(r["policy"], r["demand"], r["n"]) for r in s] == [
        ("a", "low", 3),
        ("a", "high", 3),
        ("b", "low", 3),
        ("b", "high", 3),
    ]
    assert s[3]["mean_travel_time_s_mean"] == 25.0
    assert s[3]["mean_travel_time_s_ci95"] == pytest.approx(t975(2) * 1.0 / math.sqrt(3))


def test_comparison_chart_draws_one_bar_per_policy_and_demand_with_intervals():
    fig = comparison_chart(_rows(), "mean_travel_time_s")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == [10.0, 15.0, 20.0, 25.0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["low", "high"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["a", "b"]
    from matplotlib.container import BarContainer

    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    assert len(bars) == 2
    (segments,) = bars[0].errorbar.lines[2]  # vertical error lines of policy "a"
    lengths = [seg[1][1] - seg[0][1] for seg in segments.get_segments()]
    np.testing.assert_allclose(lengths, 2 * t975(2) / math.sqrt(3), rtol=1e-6)


def test_time_space_diagram_colours_segments_by_speed_and_marks_avs():
    t = np.arange(0, 10, 1.0)
    traj = {"time": [], "vehicle": [], "x": [], "speed": [], "av": []}
    for vid, av, v in (("hdv.0", False, 20.0), ("av.1", True, 10.0)):
        for ti in t:
            traj["time"].append(ti), traj["vehicle"].append(vid), traj["x"].append(v * ti)
            traj["speed"].append(v), traj["av"].append(av)
    fig = time_space_diagram(traj, merge_x=100.0, speed_max=25.0, title="x")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    hdv, av_outline, av = ax.collections  # human-driven, AV outline, AV coloured
    assert len(hdv.get_segments()) == len(av.get_segments()) == len(t) - 1
    np.testing.assert_allclose(hdv.get_array(), 20.0)
    np.testing.assert_allclose(av.get_array(), 10.0)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["human-driven", "AV", "lane end / merge"]


def test_learning_curve_still_returns_a_figure():
    assert isinstance(learning_curve({"a": ([0, 1], [0.0, 1.0])}), Figure)
