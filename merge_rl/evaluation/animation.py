"""A headless animation (GIF) of episodes around the merge point, one panel per policy.

Drawn with matplotlib from the vehicle positions that :class:`merge_rl.evaluate.TrajectoryRecorder`
takes after each decision step, so it needs no display and no sumo-gui; written by
``python -m merge_rl.replay gif=out.gif`` (:func:`merge_rl.replay.write_gif`). Between two
decision steps (``env.action_interval_s`` apart) each vehicle's position and lane are interpolated
linearly, so frames come at any rate and a lane change is drawn as a sideways drift.

The road: its lanes as ``(lateral lane, start, end)`` stretches of the route coordinate
(:mod:`merge_rl.scenario.road`); by default the lane-drop road, two lanes up to ``merge_x`` (the
right one ends there), one after it.
AVs are red and human-driven vehicles grey, each a ``vehicle_length_m`` x 1.8 m box behind its
front position.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

AV_COLOUR = "#d62728"  # red, as in sumo-gui (merge_rl/replay.py)
HDV_COLOUR = "#8c8c8c"  # grey
ROAD_COLOUR = "#3a3a3a"
LANE_WIDTH_M = 3.2
CAR_WIDTH_M = 1.8


class _Tracks:
    """One panel's vehicles: per vehicle its sample times, front position [m], lateral lane and AV flag."""

    def __init__(self, columns: Mapping[str, Sequence]) -> None:
        t = np.asarray(columns["time"], float)
        x = np.asarray(columns["x"], float)
        lane = np.asarray(columns["lane"], float)
        av = np.asarray(columns["av"], bool)
        vid = np.asarray(columns["vehicle"])
        order = np.lexsort((t, vid))
        t, x, lane, av, vid = t[order], x[order], lane[order], av[order], vid[order]
        starts = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1]]) if len(vid) else np.array([], int)
        ends = np.r_[starts[1:], len(vid)]
        self.tracks = [(t[a:b], x[a:b], lane[a:b], bool(av[a])) for a, b in zip(starts, ends)]
        self.t_max = float(t.max()) if len(t) else 0.0

    def at(self, when: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Front x, lane (fractional while changing) and AV flag of the vehicles on the road at ``when``."""
        xs, lanes, avs = [], [], []
        for t, x, lane, av in self.tracks:
            if t[0] <= when <= t[-1]:
                xs.append(np.interp(when, t, x))
                lanes.append(np.interp(when, t, lane))
                avs.append(av)
        return np.asarray(xs), np.asarray(lanes), np.asarray(avs, bool)


def merge_animation(
    trajectories: Mapping[str, Mapping[str, Sequence]],
    path: str | Path,
    *,
    merge_x: float,
    x_range: tuple[float, float],
    speed: float = 1.0,
    fps: int = 10,
    vehicle_length_m: float = 5.0,
    title: str | None = None,
    lanes: Sequence[tuple[int, float, float]] | None = None,
) -> Path:
    """Write a GIF of ``trajectories`` (panel label -> recorder columns) to ``path``.

    ``speed``: simulated seconds per second of the GIF; ``fps``: frames per second of the GIF (a
    frame every ``speed / fps`` simulated seconds). ``x_range``: the stretch of road shown [m].
    Returns ``path``.
    """
    import matplotlib.pyplot as plt  # no window is ever shown: frames go straight to the file
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import PolyCollection

    panels = {label: _Tracks(cols) for label, cols in trajectories.items()}
    t1 = max(p.t_max for p in panels.values())
    dt = speed / fps
    times = np.arange(0.0, t1 + 1e-9, dt)  # from the episode's start (sim time 0), the same for every panel
    lo, hi = x_range
    road = list(lanes) if lanes is not None else [(0, lo, merge_x), (1, lo, hi)]
    low, top = min(r[0] for r in road), max(r[0] for r in road)

    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 0.2 + 1.0 * len(panels)), squeeze=False)
    artists = []
    for ax, label in zip(axes[:, 0], panels):
        # road: every lane over its stretch (lane centres at (lateral - 0.5) x lane width)
        for lateral, a, b in road:
            a, b = max(a, lo), min(b, hi)
            if b > a:
                ax.add_patch(
                    plt.Rectangle(
                        (a, (lateral - 1) * LANE_WIDTH_M), b - a, LANE_WIDTH_M, color=ROAD_COLOUR, linewidth=0
                    )
                )
        for lateral, a, b in road:
            if lateral > low and min(b, hi) > max(a, lo):  # lane markings between neighbours
                ax.plot(
                    [max(a, lo), min(b, hi)],
                    [(lateral - 1) * LANE_WIDTH_M] * 2,
                    color="white",
                    linestyle=(0, (4, 6)),
                    linewidth=0.8,
                )
        ax.axvline(merge_x, color="black", linestyle="--", linewidth=0.8)
        ax.set_xlim(lo, hi)
        ax.set_ylim((low - 1) * LANE_WIDTH_M - 0.6, top * LANE_WIDTH_M + 0.6)
        ax.set_yticks([])
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
        for side in ("top", "right", "left"):
            ax.spines[side].set_visible(False)
        cars = PolyCollection([], linewidths=0)
        ax.add_collection(cars)
        artists.append(cars)
    axes[-1, 0].set_xlabel("position along the road [m] (dashed: lane end / merge point)", fontsize=8)
    for ax in axes[:-1, 0]:
        ax.set_xticklabels([])
    clock = fig.text(0.99, 0.98, "", ha="right", va="top", fontsize=8)
    fig.text(
        0.01, 0.98, (title + "   " if title else "") + "red: AV, grey: human-driven", ha="left", va="top", fontsize=8
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93 if len(panels) > 1 else 0.85))

    def draw(i: int):
        when = times[i]
        for cars, tracks in zip(artists, panels.values()):
            x, lane, av = tracks.at(when)
            keep = (x > lo) & (x - vehicle_length_m < hi)
            x, lane, av = x[keep], lane[keep], av[keep]
            y = (lane - 0.5) * LANE_WIDTH_M  # lane centres: -1.6 m (lane 0), +1.6 m (lane 1), ...
            w = CAR_WIDTH_M / 2
            cars.set_verts(
                [
                    [(xi - vehicle_length_m, yi - w), (xi, yi - w), (xi, yi + w), (xi - vehicle_length_m, yi + w)]
                    for xi, yi in zip(x, y)
                ]
            )
            cars.set_facecolors([AV_COLOUR if a else HDV_COLOUR for a in av])
        clock.set_text(f"t = {when:5.1f} s   ({speed:g}x real time)")
        return [*artists, clock]

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FuncAnimation(fig, draw, frames=len(times), blit=False).save(path, writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return path
