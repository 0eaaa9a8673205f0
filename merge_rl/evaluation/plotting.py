"""Figures as matplotlib ``Figure`` objects (notebooks show them, apps save them as PNG).

Inputs are plain sequences and dicts (rows of ``results.csv``, a recorded trajectory); the only
project import is the 95% interval helper (:mod:`merge_rl.stats`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from merge_rl.stats import mean_ci95  # noqa: E402
from merge_rl.training.curves import learning_curve  # noqa: E402, F401 - re-exported

METRIC_LABELS = {
    "merge_success_rate": "merge success rate",
    "collisions_per_1000_veh": "collisions per 1000 vehicles",
    "emergency_brakes_per_1000_veh": "emergency brakes per 1000 vehicles",
    "mean_speed_mps": "mean speed [m/s]",
    "throughput_vph": "throughput past the merge [veh/h]",
    "mean_travel_time_s": "mean travel time [s]",
    "mean_delay_s": "mean delay [s]",
}


def _unique(values) -> list:
    return list(dict.fromkeys(values))


def comparison_chart(
    rows: Sequence[Mapping],
    metric: str,
    *,
    policies: Sequence[str] | None = None,
    demands: Sequence[str] | None = None,
    ylabel: str | None = None,
    title: str | None = None,
):
    """Bars of the mean of ``metric`` with 95% t-intervals, one bar per policy, grouped by demand.

    ``rows``: dicts with at least ``policy``, ``demand`` and ``metric`` (one per episode, as the
    rows of ``results.csv``); ``policies`` / ``demands`` fix the order (default: first seen).
    Groups of one episode have no interval and get no error bar.
    """
    policies = list(policies or _unique(r["policy"] for r in rows))
    demands = list(demands or _unique(r["demand"] for r in rows))
    width = 0.8 / max(len(policies), 1)
    fig, ax = plt.subplots(figsize=(max(5.0, 2.6 + 0.4 * len(policies) * len(demands)), 3.6))
    x = np.arange(len(demands), dtype=float)
    for i, policy in enumerate(policies):
        stats = [mean_ci95(r[metric] for r in rows if r["policy"] == policy and r["demand"] == d) for d in demands]
        mean = np.array([m for m, _ in stats], float)
        half = np.nan_to_num(np.array([h for _, h in stats], float))
        ax.bar(
            x + (i - (len(policies) - 1) / 2) * width,
            mean,
            width,
            yerr=half,
            capsize=3,
            label=policy,
            color=plt.cm.tab10(i % 10),
            edgecolor="black",
            linewidth=0.4,
        )
    ax.set_xticks(x, demands)
    ax.set_xlabel("demand")
    ax.set_ylabel(ylabel or METRIC_LABELS.get(metric, metric))
    n = _unique(sum(1 for r in rows if r["policy"] == p and r["demand"] == d) for p in policies for d in demands)
    ax.set_title(title or f"{METRIC_LABELS.get(metric, metric)} (mean, 95% CI, n={'/'.join(map(str, n))})", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    return fig


def time_space_diagram(
    trajectory: Mapping[str, Sequence],
    *,
    merge_x: float | None = None,
    x_range: tuple[float, float] | None = None,
    speed_max: float | None = None,
    title: str | None = None,
):
    """Position against time of every vehicle, coloured by speed; AVs drawn with a black outline.

    ``trajectory``: equal-length columns ``time`` [s], ``vehicle`` (id), ``x`` (position along the
    road [m]), ``speed`` [m/s] and ``av`` (bool), one entry per vehicle and sample (as recorded by
    :class:`merge_rl.evaluate.TrajectoryRecorder`). ``merge_x``: the lane end / merge point [m], drawn
    as a dashed line; ``x_range`` clips the shown road; ``speed_max`` tops the colour scale
    (default: the fastest sample).
    """
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    t = np.asarray(trajectory["time"], float)
    x = np.asarray(trajectory["x"], float)
    v = np.asarray(trajectory["speed"], float)
    av = np.asarray(trajectory["av"], bool)
    vid = np.asarray(trajectory["vehicle"])
    vmax = speed_max or (float(v.max()) if len(v) else 1.0)
    norm = plt.Normalize(0.0, vmax)
    cmap = plt.get_cmap("RdYlGn")
    segs = {False: [], True: []}
    colours = {False: [], True: []}
    order = np.lexsort((t, vid)) if len(t) else np.array([], int)
    t, x, v, av, vid = t[order], x[order], v[order], av[order], vid[order]
    same = (vid[1:] == vid[:-1]) if len(t) else np.array([], bool)
    for i in np.flatnonzero(same):
        segs[bool(av[i])].append(((t[i], x[i]), (t[i + 1], x[i + 1])))
        colours[bool(av[i])].append(0.5 * (v[i] + v[i + 1]))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.add_collection(
        LineCollection(segs[False], array=np.asarray(colours[False]), cmap=cmap, norm=norm, linewidths=0.9)
    )
    if segs[True]:
        ax.add_collection(LineCollection(segs[True], colors="black", linewidths=2.6))
        ax.add_collection(
            LineCollection(segs[True], array=np.asarray(colours[True]), cmap=cmap, norm=norm, linewidths=1.4)
        )
    if len(t):
        ax.set_xlim(float(t.min()), float(t.max()))
        ax.set_ylim(*(x_range or (float(x.min()), float(x.max()))))
    if merge_x is not None:
        ax.axhline(merge_x, color="black", linestyle="--", linewidth=0.8)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, label="speed [m/s]")
    handles = [
        Line2D([], [], color="tab:green", lw=0.9, label="human-driven"),
        Line2D([], [], color="tab:green", lw=1.4, path_effects=_outline(), label="AV"),
    ]
    if merge_x is not None:
        handles.append(Line2D([], [], color="black", ls="--", lw=0.8, label="lane end / merge"))
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position along the road [m]")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def _outline():
    import matplotlib.patheffects as pe

    return [pe.Stroke(linewidth=2.6, foreground="black"), pe.Normal()]
