"""Inflow against outflow on the ``bottleneck`` preset (Flow's 4 -> 2 -> 1 lane zipper bottleneck),
human drivers only, per drivers preset: does SUMO give it a capacity drop?

    python experiments/bottleneck_inflow_outflow.py [--drivers krauss krauss_calibrated eidm]
        [--inflows 1000 1400 1800 2200 2600 3000] [--seeds 1 2] [--end-s 900] [--from-s 300]
        [--jobs 1] [--step-s 0.5] [--json experiments/results/bottleneck_inflow_outflow.json]

Flow's bottleneck papers (Vinitsky et al., 2018) report outflow rising with inflow to ~1,400 veh/h
and falling past it (scaling 1), the capacity drop their controllers recover; Flow's maintainers
note that it stopped reproducing after SUMO updates. Here the preset's network
(``conf/road/bottleneck.yaml``, built by :mod:`merge_rl.scenario.network`) is fed an inflow spread
evenly over its four lanes (SUMO ``<flow>``s, evenly spaced, ``departSpeed=max``), every vehicle a
human of the drivers preset (``conf/drivers/<name>.yaml``: the env's ``hdv`` vType, max speed the
env's 25 m/s, lanes 23 m/s) with SUMO's LC2013; ``--step-s`` steps (0.5 s; the env steps 0.25 s),
no teleports. The outflow is the vehicles arriving at the exit from ``--from-s`` to ``--end-s``
over that time; the backlog is the vehicles not yet inserted at ``--end-s``. Each run is one ``sumo`` process (its summary output is
read back), ``--jobs`` at a time. Results: the JSON (per drivers, seed and inflow), a table printed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from omegaconf import OmegaConf

from merge_rl.scenario.drivers import DriversConfig, hdv_vtype_xml
from merge_rl.scenario.network import PRESET_ROUTES, preset_network, sumo_binary

ROOT = Path(__file__).resolve().parents[1]  # this checkout's presets (conf/)

STEP_S = 0.5
HDV_MAX_SPEED_MPS = 25.0  # the env's speed_limit_mps, the humans' maxSpeed in every episode


def network() -> Path:
    road = OmegaConf.load(ROOT / "conf" / "road" / "bottleneck.yaml")
    return preset_network(
        "bottleneck",
        approach_length_m=road.approach_length_m,
        downstream_length_m=road.downstream_length_m,
        speed_limit_mps=road.speed_mps,
        middle_length_m=road.middle_length_m,
    )


def drivers(name: str) -> DriversConfig:
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "drivers" / f"{name}.yaml"))
    return DriversConfig(**cfg)


def run(
    net: Path, driver: str, inflow_vph: float, seed: int, end_s: float, from_s: float, step_s: float = STEP_S
) -> dict:
    """One simulation: the outflow [veh/h] from ``from_s`` to ``end_s`` and the backlog at ``end_s``."""
    with tempfile.TemporaryDirectory(prefix="bottleneck_") as tmp:
        routes, summary = Path(tmp) / "r.rou.xml", Path(tmp) / "summary.xml"
        edges = " ".join(PRESET_ROUTES["bottleneck"][0])
        flows = "".join(
            f'  <flow id="hdv.{lane}" type="hdv" route="main" begin="0" end="{end_s}" '
            f'vehsPerHour="{inflow_vph / 4}" departLane="{lane}" departSpeed="max"/>\n'
            for lane in range(4)
        )
        routes.write_text(
            f"<routes>\n  {hdv_vtype_xml(drivers(driver), HDV_MAX_SPEED_MPS)}\n"
            f'  <route id="main" edges="{edges}"/>\n{flows}</routes>\n'
        )
        cmd = [sumo_binary("sumo"), "-n", str(net), "-r", str(routes), "--step-length", str(step_s)]
        cmd += ["--end", str(end_s), "--seed", str(seed), "--time-to-teleport", "-1", "--no-step-log", "true"]
        cmd += ["--no-warnings", "true", "--duration-log.disable", "true", "--summary-output", str(summary)]
        subprocess.run(cmd, check=True, capture_output=True)
        steps = [(float(s.get("time")), s) for s in ET.parse(summary).getroot().iter("step")]
        at = {t: s for t, s in steps}
        start = at[min(at, key=lambda t: abs(t - from_s))]
        end = steps[-1][1]
        arrived = int(end.get("arrived")) - int(start.get("arrived"))
        return {
            "drivers": driver,
            "seed": seed,
            "inflow_vph": inflow_vph,
            "outflow_vph": arrived * 3600.0 / (end_s - from_s),
            "backlog": int(end.get("waiting")),
        }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--drivers", nargs="+", default=["krauss", "krauss_calibrated", "eidm"])
    p.add_argument("--inflows", nargs="+", type=float, default=[1000, 1400, 1800, 2200, 2600, 3000])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--end-s", type=float, default=900.0)
    p.add_argument("--from-s", type=float, default=300.0)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--step-s", type=float, default=STEP_S, help="SUMO's step [s] (the env's: 0.25)")
    p.add_argument("--json", type=Path, default=ROOT / "experiments" / "results" / "bottleneck_inflow_outflow.json")
    a = p.parse_args(argv)
    net = network()
    jobs = [(d, q, s) for d in a.drivers for s in a.seeds for q in a.inflows]
    with ThreadPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(lambda j: run(net, *j, a.end_s, a.from_s, a.step_s), jobs))
    out = {
        "road": "bottleneck",
        "step_s": a.step_s,
        "window_s": [a.from_s, a.end_s],
        "command": "python experiments/bottleneck_inflow_outflow.py " + " ".join(argv or []),
        "runs": rows,
    }
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1) + "\n")
    print("| drivers | seed | " + " | ".join(f"{q:.0f}" for q in a.inflows) + " |")
    print("|---|---|" + "---|" * len(a.inflows))
    for d in a.drivers:
        for s in a.seeds:
            flows = [r["outflow_vph"] for r in rows if r["drivers"] == d and r["seed"] == s]
            print(f"| {d} | {s} | " + " | ".join(f"{f:.0f}" for f in flows) + " |")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
