"""SUMO alone at an acceleration lane that joins the motorway through a minor link: do AVs driven by
TraCI requests collide there?

    python experiments/junction_join_probe.py [--seeds 3] [--horizon-s 600] [--json PATH]

No env, no policy: libsumo and the TraCI calls the env makes, nothing else. Each case is a small
netconvert network: an edge whose right lane is an acceleration lane that goes on through a *minor*
link (``state="m"``) into the rightmost lane of the next edge, beside the *major* link (``state="M"``)
of the lane next to it (1 or 4 lanes beside it; junction radius 0 / netconvert's default / 12 m;
lanes spread from the right or the centre). Human drivers (SUMO's Krauss and LC2013) fill the
through lanes (1,200 or 2,000 veh/h per lane), some also the acceleration lane; AVs enter on the acceleration lane with
lane-change mode 512 (no own decisions, requests keep safety gaps) and, per ``control``:

- ``keep``: never asked to merge: every AV drives through the minor link;
- ``request``: asked every 1.5 s to merge (``changeLaneRelative(+1, 1.5)``), as always_merge does;
- ``late``: asked only in the last 30 m before the junction, the requests that a junction's foe
  model may see too late (a vehicle changing onto the major approach just before it);
- ``hesitant``: ``late``, and slowed to 5 m/s over the last 60 m (``slowDown``), so it crosses the
  minor link slowly in front of faster traffic, as a gap-accepting AV does.

Counted per case: collisions by SUMO's type (``getCollisions()`` after every step), emergency brakes
(SUMO's statistic), AVs that drove through the minor link, and lane changes on the road past the
junction that no request asked for there. Results: ``experiments/results/junction_join_probe.json``;
read in ``docs/results/safety.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import tempfile
from pathlib import Path

from merge_rl.scenario.network import sumo_binary

RESULTS = Path(__file__).parent / "results" / "junction_join_probe.json"
CONTROLS = ("keep", "request", "late", "hesitant")
# per through lane: free flow where AVs find gaps and cross the minor link, and dense where they must wait
MAIN_VPH = (1200.0, 2000.0)


def build(tmp: Path, beside: int, radius: float | None, spread: str, accel_m: float = 300.0) -> Path:
    """``acc`` (1 + ``beside`` lanes, lane 0 the acceleration lane) -> ``down`` (``beside`` lanes): lane 0
    joins lane 0 through a minor link, lane i + 1 continues as lane i."""
    r = "" if radius is None else f' radius="{radius}"'
    (tmp / "n.nod.xml").write_text(
        f'<nodes><node id="a" x="0" y="0"/><node id="j" x="{accel_m}" y="0"{r}/>'
        f'<node id="e" x="{accel_m + 800}" y="0"/></nodes>'
    )
    (tmp / "n.edg.xml").write_text(
        f'<edges><edge id="acc" from="a" to="j" numLanes="{beside + 1}" speed="30" spreadType="{spread}"/>'
        f'<edge id="down" from="j" to="e" numLanes="{beside}" speed="30" spreadType="{spread}"/></edges>'
    )
    conns = ['<connection from="acc" to="down" fromLane="0" toLane="0"/>']
    conns += [f'<connection from="acc" to="down" fromLane="{i + 1}" toLane="{i}"/>' for i in range(beside)]
    (tmp / "n.con.xml").write_text("<connections>" + "".join(conns) + "</connections>")
    net = tmp / f"join_{beside}_{radius}_{spread}.net.xml"
    subprocess.run(
        [sumo_binary("netconvert"), "-n", str(tmp / "n.nod.xml"), "-e", str(tmp / "n.edg.xml")]
        + ["-x", str(tmp / "n.con.xml"), "-o", str(net), "--no-warnings", "true"],
        check=True,
        capture_output=True,
    )
    states = [
        line for line in net.read_text().splitlines() if '<connection from="acc"' in line and 'toLane="0"' in line
    ]
    assert any('state="m"' in s for s in states) and any('state="M"' in s for s in states), states
    return net


def minor_via(net: Path) -> str:
    """The internal lane of the minor link (the acceleration lane's way through the junction)."""
    for line in net.read_text().splitlines():
        if '<connection from="acc"' in line and 'fromLane="0"' in line and 'state="m"' in line:
            return line.split('via="')[1].split('"')[0]
    raise ValueError(f"{net} has no minor link from the acceleration lane")


def run_case(
    net: Path, beside: int, control: str, seed: int, horizon_s: float, main_vph: float, accel_m: float = 300.0
) -> dict:
    import libsumo

    tmp = net.parent
    flows = [
        f'<flow id="h{i}" type="hdv" route="r" begin="0" end="{horizon_s}" vehsPerHour="{main_vph}" '
        f'departLane="{i}" departSpeed="max"/>'
        for i in range(1, beside + 1)
    ]
    flows += [
        f'<flow id="h0" type="hdv" route="r" begin="0" end="{horizon_s}" vehsPerHour="300" departLane="0" departSpeed="max"/>',
        f'<flow id="av" type="av" route="r" begin="0" end="{horizon_s}" vehsPerHour="600" departLane="0" departSpeed="max"/>',
    ]
    routes = tmp / "probe.rou.xml"
    routes.write_text(
        '<routes><vType id="hdv"/><vType id="av"/><route id="r" edges="acc down"/>' + "".join(flows) + "</routes>"
    )
    libsumo.start(
        [sumo_binary("sumo"), "-n", str(net), "-r", str(routes), "--step-length", "0.25", "--seed", str(seed)]
        + ["--collision.check-junctions", "true", "--collision.mingap-factor", "0", "--collision.action", "remove"]
        + ["--time-to-teleport", "120", "--no-step-log", "true", "--no-warnings", "true"]
    )
    out = {"collisions": {}, "emergency_brakes": 0.0, "minor_link_passes": 0, "unasked_changes_past_junction": 0}
    via = minor_via(net)
    last: dict[str, str] = {}
    asked_past: dict[str, bool] = {}
    slowed: set[str] = set()
    try:
        for k in range(int(horizon_s / 0.25)):
            libsumo.simulationStep()
            for v in libsumo.simulation.getDepartedIDList():
                if v.startswith("av"):
                    libsumo.vehicle.setLaneChangeMode(v, 512)
            for c in libsumo.simulation.getCollisions():
                out["collisions"][c.type] = out["collisions"].get(c.type, 0) + 1
            for v in libsumo.vehicle.getIDList():
                if not v.startswith("av"):
                    continue
                lane = libsumo.vehicle.getLaneID(v)
                prev = last.get(v, "")
                if lane == via and prev != via:
                    out["minor_link_passes"] += 1
                if prev.startswith("down_") and lane.startswith("down_") and prev != lane and not asked_past.get(v):
                    out["unasked_changes_past_junction"] += 1
                last[v] = lane
                if k % 6 or lane != "acc_0" or control == "keep":
                    continue
                to_end = accel_m - libsumo.vehicle.getLanePosition(v)
                if control == "hesitant" and to_end < 60 and v not in slowed:
                    libsumo.vehicle.slowDown(v, 5.0, 1.5)
                    slowed.add(v)
                if control == "request" or to_end < 30:
                    libsumo.vehicle.changeLaneRelative(v, 1, 1.5)
        out["emergency_brakes"] = float(libsumo.simulation.getParameter("", "stats.safety.emergencyBraking"))
    finally:
        libsumo.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--horizon-s", type=float, default=600.0)
    ap.add_argument("--json", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="junction_join_") as d:
        for beside, radius, spread in itertools.product((1, 4), (0.0, None, 12.0), ("right", "center")):
            net = build(Path(d), beside, radius, spread)
            for main_vph, control, seed in itertools.product(MAIN_VPH, CONTROLS, range(1, args.seeds + 1)):
                r = run_case(net, beside, control, seed, args.horizon_s, main_vph)
                row = {"beside": beside, "radius": radius, "spread": spread, "main_vph": main_vph}
                row.update(control=control, seed=seed, **r)
                rows.append(row)
                print(json.dumps(row), flush=True)
    total = sum(sum(r["collisions"].values()) for r in rows)
    passes = sum(r["minor_link_passes"] for r in rows)
    summary = {"cases": len(rows), "collisions": total, "minor_link_passes": passes, "horizon_s": args.horizon_s}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
