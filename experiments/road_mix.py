"""The road distribution of ``experiment=general`` (``conf/mix/general.yaml``): the presets and the
generated roads whose discharge the safety suite measured, each with its capacity.

    python experiments/road_mix.py [--safety experiments/results/safety/results.csv]
                                   [--max-through-lanes 3] [--preset-weight 10] [--out conf/mix/general.yaml]

A generated road's capacity is the discharge the safety suite measured on it (SUMO's drivers only,
``merge_rl.evaluation.safety.discharge_vph``); a preset's is measured here the same way. Roads the
project refused are not in the safety rows and so not in the mix; roads with more through lanes than
``--max-through-lanes`` are left out (their slots cost the update the most). Generated roads from
seed 500 on are never drawn here: the held-out roads of ``experiments/general.py``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from merge_rl.evaluation.road_suite import HELD_OUT_FIRST_SEED
from merge_rl.evaluation.safety import road_discharge_vph

#: presets, each with its through lanes (the lanes that continue past the merge)
PRESETS = {"lane_drop": 1, "lane_drop_3": 2, "on_ramp": 2}


def generated_capacities(path: Path, max_through_lanes: int) -> list[dict]:
    roads: dict[int, dict] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            seed = int(row["road"])
            if seed >= HELD_OUT_FIRST_SEED or int(row["through_lanes"]) > max_through_lanes:
                continue
            roads.setdefault(seed, {"preset": "generated", "seed": seed, "capacity_vph": float(row["discharge_vph"])})
    return [roads[k] for k in sorted(roads)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--safety", type=Path, default=Path("experiments/results/safety/results.csv"))
    ap.add_argument("--max-through-lanes", type=int, default=3)
    ap.add_argument("--preset-weight", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path("conf/mix/general.yaml"))
    args = ap.parse_args(argv)
    entries = []
    for preset, lanes in PRESETS.items():
        cap = road_discharge_vph([f"road={preset}", "scenario=cooperative"], lanes)
        print(f"{preset}: {cap:.0f} veh/h", flush=True)
        entries.append({"preset": preset, "capacity_vph": round(cap, 1), "weight": args.preset_weight})
    entries += generated_capacities(args.safety, args.max_through_lanes)
    lines = [
        "# @package env.mix",
        "# The road distribution of experiment=general, written by experiments/road_mix.py: the presets (each",
        f"# drawn {args.preset_weight:g}x as often as a generated road) and the generated roads the safety suite",
        f"# measured with at most {args.max_through_lanes} through lanes; capacity_vph is each road's measured",
        "# discharge (SUMO's drivers only). Generated roads from seed 500 on are held out of it.",
        "roads:",
    ]
    for e in entries:
        lines.append("  - {" + ", ".join(f"{k}: {v}" for k, v in e.items()) + "}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out} ({len(entries)} roads)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
