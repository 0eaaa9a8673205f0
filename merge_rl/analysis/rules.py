"""The rule sweep's grids (``experiments/rule_sweep.py``; ``benchmarks/headroom.py --grid full``)."""

from __future__ import annotations

GRIDS: dict[str, dict[str, list[float]]] = {  # rule -> parameter -> values (each grid holds the default)
    "zipper": {"zipper_m": [25, 50, 100, 150, 200, 300]},
    "gap_acceptance": {"gap_headway_s": [0.5, 1.0, 1.5, 2.0, 3.0]},
    "courtesy": {"courtesy_gap_m": [5, 10, 20], "courtesy_distance_m": [100, 150, 200, 300]},
}
