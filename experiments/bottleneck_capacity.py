"""Bottleneck capacity: the discharge rate (veh/h) of the merge, measured downstream of a standing queue,
and the maximum flow it held before the queue formed (the capacity drop between the two).

    python experiments/bottleneck_capacity.py [--seeds 5] [--warmup-s 120] [--window-s 600]
                                              [--demand-vph 4000] [--road lane_drop] [--jobs 1] [--json PATH]
                                              [--drivers krauss] [--step-s 300] [--hold-s 600]

Why downstream of a standing queue: the capacity of a bottleneck is the flow it discharges while
it is saturated, i.e. while a queue stands upstream of it so that it never waits for arrivals;
counting at a lower demand measures the demand, not the road. So a preset road
(``--road``, default ``lane_drop``: two-lane ``approach``, right lane 0 ending at 300 m, then a
single-lane ``downstream``), read through :class:`merge_rl.scenario.road.Road`, is fed well above
capacity (``--demand-vph`` over every entry lane, half of each route's on its lanes that must
merge), every vehicle an HDV driven by SUMO's LC2013 (``av_share=0``; LC2013 cooperates with
mergers), at constant Poisson rates (the episode/segment flow jitter is off, so the overload never
dips). After ``--warmup-s`` an induction loop (E1) 100 m down each lane of the exit edge counts the
vehicles passing it for ``--window-s``: capacity = count / window x 3600. The cooperative scenario
places its demand levels at 0.8x / 1.0x / 1.2x the mean capacity (rounded to 10 veh/h).

Where the queue stands, checked and printed per run: LC2013 merges all along the approach
(median 70-180 m after the entry, depending on the seed), not at the lane end, so the queue is the
insertion backlog at the entry (pending vehicles: due but not yet inserted) and the dense, slow
approach (~8 m/s on both lanes), not vehicles waiting at the lane end. ``queue_stands`` means the backlog grew over the window in every run.
Also printed: the share of 1 s samples with a vehicle waiting (< 0.5 m/s) in the last 10 m of the
ending lane, halted vehicles and mean speed on the zone's merging ("right") and continuing ("left")
lanes (an empty lane reads the speed limit), the number and route positions ``s`` of the changes off
the merging lanes, teleports (left out of the count) and colliding vehicles. While writing this, the
rate came out the same (~2,500 veh/h) for demands 2,800 to 8,000 veh/h and right-lane shares 0.25 to
1.0: it is the road's, not the demand's.

The humans drive by ``--drivers`` (a preset of ``conf/drivers``, default ``krauss``: SUMO's
Krauss defaults, what the env drove before drivers were a config group).

Breakdown (one more run per seed, :func:`measure_ramp`): the field reads the capacity drop as the
queue discharge against the highest flow held *before* the queue formed (6 % lower in Hall &
Agyemang-Duah 1991, up to 10 % in Cassidy & Bertini 1999). The demand, evenly spaced on every
entry lane, steps up by 50 veh/h per exit lane every ``--step-s`` from 1,500 to 3,000 veh/h per
exit lane (after ``--step-s`` at 600 for the free-flow speed), then holds 3,600 for ``--hold-s``;
the queue has formed once the insertion backlog stays above 0 to the end. Max flow before
breakdown = the highest 5-min exit flow (the same E1s) in a window ending before then; queue
discharge = the exit flow from 120 s after it to the end; drop = 1 - discharge / max, per seed.
With ``--drivers`` the (drivers, road) cell is also written into
``experiments/results/drivers_calibration.json`` (the other cells kept), and ``--json`` only
where given.

For contrast, the same demand all on the continuing lane (``right_lane_share=0``): no merge, and
the rate is the arrival limit of a single inserting lane (SUMO's insertion at ``departSpeed=max``
needs a larger gap than car-following at capacity), which is not the road's capacity.

Each simulation runs in its own spawned process (libsumo allows one simulation per process), with
the env's SUMO command line (``merge_rl.envs.sumo_session.sumo_command``, which imports without
torch: a measuring process stays light), ``--jobs`` at a time. Results go to
``experiments/results/bottleneck_capacity.json``; CI runs the plumbing on a tiny budget
(``tests/test_benchmarks.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import os
import shutil
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# the inflow's split per case and road, shared with benchmarks/headroom.py's cells
from merge_rl.analysis.capacity import CASES, merging_share

DETECTOR_POS_M = 100.0  # E1 position on each lane of the exit edge, metres past its start (lane_drop: the merge point)
LANE_END_M = 10.0  # "at the lane end": within this distance of the end of the ending lane ...
WAITING_MPS = 0.5  # ... and slower than this (the env's stuck_distance_m / stuck_speed_mps)
LEVELS = (0.8, 1.0, 1.2)


# the demand ramp (per lane of the exit edge): free flow, then steps from below any driver set's
# capacity here to above it, then an overload held so that the queue stands
FREE_VPH = 600.0
RAMP_FROM_VPH = 1500.0
RAMP_TO_VPH = 3000.0
RAMP_STEP_VPH = 50.0
HOLD_VPH = 3600.0
BIN_S = 60.0  # demand steps and exit counts
PEAK_WINDOW_S = 300.0  # the flow held before breakdown: the highest 5-min exit flow, as in the field
SETTLE_S = 120.0  # the queue discharge is counted from this long after the breakdown
FREE_HEADWAY_S = 5.0  # a vehicle this far behind its leader drives freely (its speed: the free-flow speed)


def drivers_preset(name: str):
    """The :class:`~merge_rl.scenario.drivers.DriversConfig` of ``conf/drivers/<name>.yaml``, validated."""
    from omegaconf import OmegaConf

    from merge_rl.scenario.drivers import DriversConfig

    path = Path(__file__).resolve().parents[1] / "conf" / "drivers" / f"{name}.yaml"
    if not path.is_file():
        names = sorted(f.stem for f in path.parent.glob("*.yaml"))
        raise SystemExit(f"--drivers must name a preset of conf/drivers ({', '.join(names)}), got {name!r}")
    drivers = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DriversConfig), OmegaConf.load(path)))
    drivers.validate()
    return drivers


def _exit_loops(road, work: Path) -> tuple[list[str], Path]:
    """One E1 per lane of the exit edge, DETECTOR_POS_M past its start (the whole discharge crosses them)."""
    exit_lanes = sorted(
        (lane for lane in road.lanes.values() if lane.edge == road.routes[0][-1]), key=lambda x: x.index
    )
    loops = [f"capacity_{lane.index}" for lane in exit_lanes]
    additional = work / "detector.add.xml"
    additional.write_text(
        "<additional>\n"
        + "".join(
            f'  <inductionLoop id="{loop}" lane="{lane.id}" pos="{min(DETECTOR_POS_M, lane.length / 2):g}" period="60" '
            f'file="{work / "e1.xml"}"/>\n'
            for loop, lane in zip(loops, exit_lanes)
        )
        + "</additional>\n"
    )
    return loops, additional


def _start_sumo(libsumo, road, routes: Path, additional: Path, ec, seed: int) -> None:
    """The env's SUMO command line (:func:`merge_rl.envs.sumo_session.sumo_command`, which imports
    without torch) with this run's routes, detectors and seed."""
    from merge_rl.envs.sumo_session import SumoOptions, sumo_command

    opts = SumoOptions(
        net_file=road.net_file,
        step_length_s=ec.step_length_s,
        time_to_teleport_s=ec.time_to_teleport_s,
        collision_action=getattr(ec.collision_action, "value", ec.collision_action),
        emergency_decel_mps2=ec.emergency_decel_mps2,
        extra_args=tuple(ec.sumo_extra_args),
    )
    command = [*sumo_command(opts), "--route-files", str(routes), "--additional-files", str(additional)]
    libsumo.start([*command, "--seed", str(seed)])


def measure_one(
    right_lane_share: float,
    seed: int,
    demand_vph: float,
    warmup_s: float,
    window_s: float,
    preset: str = "lane_drop",
    drivers=None,
) -> dict:
    """One simulation (in a fresh process): vehicles past the E1s in the window, and the queue's state."""
    import libsumo

    from merge_rl.config import EnvConfig, RoadConfig
    from merge_rl.scenario import DemandSpec, write_routes

    ec = EnvConfig(road=RoadConfig(preset=preset))
    road = ec.road_model
    work = Path(tempfile.mkdtemp(prefix="merge_rl_capacity_"))
    end_s = warmup_s + window_s
    spec = DemandSpec(
        flow_vph=demand_vph,
        merging_lane_share=right_lane_share,
        av_share=0.0,
        horizon_s=end_s,
        episode_jitter=0.0,
        segment_jitter=0.0,
        speed_limit_mps=ec.speed_limit_mps,
    )
    routes = write_routes(spec, seed, work / "routes.rou.xml", road, drivers)
    loops, additional = _exit_loops(road, work)
    dt = ec.step_length_s
    _start_sumo(libsumo, road, routes, additional, ec, seed)
    # "right" = the zone's lanes that must merge, "left" = those that continue (lane_drop: approach_0 / approach_1)
    zone = sorted(road.zone_lanes, key=lambda x: (x.s0, x.index))
    right = [lane.id for lane in zone if lane.merging]
    left = [lane.id for lane in zone if not lane.merging]
    # the lane ends: where a merging lane ends or joins another
    lane_end = {
        lane.id: libsumo.lane.getLength(lane.id) - LANE_END_M for lane in zone if lane.kind in ("ends", "joins")
    }
    sample_every = int(round(1.0 / dt))  # queue samples once per simulated second
    seen: set[str] = set()
    teleported: set[str] = set()
    crossings: list[float] = []  # times at which counted vehicles reached an E1 (within the window)
    teleports_in_window = colliding = departed_in_window = 0
    samples = waiting_at_end = halted_right = halted_left = speed_right = speed_left = 0
    lane_of: dict[str, bool] = {}  # whether each vehicle was last seen on a merging zone lane
    merge_positions: list[float] = []  # route coordinate s of each change off a merging lane, in the window
    changes_to_right = 0
    pending_start = pending_end = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    step = 0
    while libsumo.simulation.getTime() < end_s - 1e-9:
        libsumo.simulationStep()
        step += 1
        now = libsumo.simulation.getTime()
        measuring = now > warmup_s + 1e-9
        new_teleports = libsumo.simulation.getStartingTeleportIDList()
        teleported.update(new_teleports)
        for loop in loops:
            for vid in libsumo.inductionloop.getLastStepVehicleIDs(loop):
                if vid not in seen:
                    seen.add(vid)
                    if measuring and vid not in teleported:
                        crossings.append(now)
        for lane in left:  # where the merges happen
            for vid in libsumo.lane.getLastStepVehicleIDs(lane):
                if lane_of.get(vid) is True and measuring:
                    merge_positions.append(road.s(lane, libsumo.vehicle.getLanePosition(vid)))
                lane_of[vid] = False
        for lane in right:
            for vid in libsumo.lane.getLastStepVehicleIDs(lane):
                changes_to_right += lane_of.get(vid) is False and measuring  # LC2013 keeping right onto a merging lane
                lane_of[vid] = True
        if not measuring:
            if now >= warmup_s - 1e-9:
                pending_start = len(libsumo.simulation.getPendingVehicles())
            continue
        teleports_in_window += len(new_teleports)
        colliding += libsumo.simulation.getCollidingVehiclesNumber()
        departed_in_window += libsumo.simulation.getDepartedNumber()
        if step % sample_every == 0:
            samples += 1
            halted_right += sum(libsumo.lane.getLastStepHaltingNumber(lane) for lane in right)
            halted_left += sum(libsumo.lane.getLastStepHaltingNumber(lane) for lane in left)
            # per lane the limit when empty; over several lanes their mean
            speed_right += statistics.fmean(libsumo.lane.getLastStepMeanSpeed(lane) for lane in right)
            speed_left += statistics.fmean(libsumo.lane.getLastStepMeanSpeed(lane) for lane in left)
            waiting_at_end += any(
                libsumo.vehicle.getLanePosition(v) >= end and libsumo.vehicle.getSpeed(v) < WAITING_MPS
                for lane, end in lane_end.items()
                for v in libsumo.lane.getLastStepVehicleIDs(lane)
            )
    pending_end = len(libsumo.simulation.getPendingVehicles())
    version = libsumo.getVersion()[1]
    libsumo.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    shutil.rmtree(work, ignore_errors=True)
    half = warmup_s + window_s / 2
    first = sum(t <= half for t in crossings)
    samples = max(samples, 1)
    return dict(
        right_lane_share=right_lane_share,
        seed=seed,
        count=len(crossings),
        rate_vph=len(crossings) / window_s * 3600.0,
        # stationarity: the two halves of the window should agree within Poisson noise
        first_half_vph=first / (window_s / 2) * 3600.0,
        second_half_vph=(len(crossings) - first) / (window_s / 2) * 3600.0,
        inserted_vph=departed_in_window / window_s * 3600.0,
        lane_end_wait_share=waiting_at_end / samples,
        halted_right_mean=halted_right / samples,
        halted_left_mean=halted_left / samples,
        speed_right_mean_mps=speed_right / samples,
        speed_left_mean_mps=speed_left / samples,
        merges=len(merge_positions),
        changes_to_ending_lane=changes_to_right,
        merge_position_quartiles_m=statistics.quantiles(merge_positions, n=4) if len(merge_positions) > 1 else [],
        pending_start=pending_start,
        pending_end=pending_end,
        teleports_in_window=teleports_in_window,
        teleported_total=len(teleported),
        colliding_vehicles_in_window=colliding,
        wall_s=wall,
        cpu_s=cpu,
        sumo_version=version,
    )


def ramp_levels(lanes: int, step_s: float, hold_s: float) -> list[float]:
    """The ramp's demand per BIN_S [veh/h over every entry lane]: FREE_VPH for ``step_s`` (free flow),
    then RAMP_FROM_VPH to RAMP_TO_VPH in RAMP_STEP_VPH steps of ``step_s`` each, then HOLD_VPH for
    ``hold_s``; all per lane of the exit edge (``lanes``)."""
    per_step = max(1, int(round(step_s / BIN_S)))
    steps = int(round((RAMP_TO_VPH - RAMP_FROM_VPH) / RAMP_STEP_VPH)) + 1
    levels = [FREE_VPH] * per_step
    for k in range(steps):
        levels += [RAMP_FROM_VPH + k * RAMP_STEP_VPH] * per_step
    levels += [HOLD_VPH] * max(1, int(round(hold_s / BIN_S)))
    return [lanes * v for v in levels]


def ramp_departures(
    road, seed: int, demand: list[float], share: float = CASES["merge"]
) -> list[tuple[float, int, bool]]:
    """Departures ``(time_s, entry, False)`` (every vehicle human) of the demand ``demand`` (veh/h per
    BIN_S), split over the entry lanes as the env's (half of a route's on its lanes that must merge),
    evenly spaced on each lane from a phase drawn from ``seed``: the merge breaks down when the demand
    exceeds what it holds, not on a random surge, so the flow held before breakdown is the road's and
    the drivers' (the field's sustained pre-queue flow), and a seed varies the phases and SUMO's
    driver imperfection."""
    import numpy as np

    from merge_rl.scenario.demand import entry_shares

    shares = entry_shares(road.entry_lanes, road.route_shares, share)
    rng = np.random.default_rng(seed)
    end_s = len(demand) * BIN_S
    out = []
    for entry, share in enumerate(shares):
        if share <= 0:
            continue
        t = float(rng.uniform(0.0, 3600.0 / (demand[0] * share)))
        while t < end_s:
            out.append((t, entry, False))
            t += 3600.0 / (demand[min(int(t // BIN_S), len(demand) - 1)] * share)
    out.sort(key=lambda d: (d[0], d[1]))
    return out


def measure_ramp(seed: int, preset: str, drivers, step_s: float, hold_s: float) -> dict:
    """One simulation of a demand that steps up into an overload (:func:`ramp_levels`, in a fresh process):
    the highest PEAK_WINDOW_S exit flow held before the queue formed and the exit flow once it stood.

    The queue has formed once the insertion backlog (vehicles due at the entry but not yet inserted:
    the queue reaches back over the whole approach) stays above 0 until the end; windows ending before
    then count as before breakdown, the queue discharge is the exit flow from SETTLE_S after it to the
    end. Also the free-flow speed (vehicles FREE_HEADWAY_S or more behind their leader at the exit E1)
    and the mean and median time headway (front to front, same lane) at the E1 in the peak window
    and in the discharge (the median comes in SUMO steps)."""
    import libsumo

    from merge_rl.config import EnvConfig, RoadConfig
    from merge_rl.scenario import DemandSpec, write_routes

    cpu0, wall0 = time.process_time(), time.perf_counter()
    ec = EnvConfig(road=RoadConfig(preset=preset))
    road = ec.road_model
    work = Path(tempfile.mkdtemp(prefix="merge_rl_ramp_"))
    lanes = sum(1 for lane in road.lanes.values() if lane.edge == road.routes[0][-1])
    demand = ramp_levels(lanes, step_s, hold_s)
    share = merging_share(preset)
    departures = ramp_departures(road, seed, demand, share)
    end_s = len(demand) * BIN_S
    spec = DemandSpec(flow_vph=0.0, merging_lane_share=share, av_share=0.0, horizon_s=end_s)
    routes = write_routes(spec, seed, work / "routes.rou.xml", road, drivers, departures)
    loops, additional = _exit_loops(road, work)
    _start_sumo(libsumo, road, routes, additional, ec, seed)
    dt = ec.step_length_s
    sample_every = int(round(1.0 / dt))
    zone = [lane.id for lane in road.zone_lanes]
    seen: set[str] = set()
    teleported: set[str] = set()
    crossings: list[tuple[float, int, float]] = []  # (time, exit lane, speed) of each vehicle at an E1
    last_empty_s = 0.0  # the latest second without an insertion backlog
    speed_sum = [0.0] * len(demand)  # per bin: mean speed over the zone's vehicles, sampled each second
    speed_n = [0] * len(demand)
    pending_bins = [0] * len(demand)
    step = 0
    while libsumo.simulation.getTime() < end_s - 1e-9:
        libsumo.simulationStep()
        step += 1
        now = libsumo.simulation.getTime()
        teleported.update(libsumo.simulation.getStartingTeleportIDList())
        for lane_index, loop in enumerate(loops):
            for vid in libsumo.inductionloop.getLastStepVehicleIDs(loop):
                if vid not in seen:
                    seen.add(vid)
                    if vid not in teleported:
                        crossings.append((now, lane_index, libsumo.vehicle.getSpeed(vid)))
        if step % sample_every == 0:
            k = min(int((now - 1e-9) // BIN_S), len(demand) - 1)
            pending = len(libsumo.simulation.getPendingVehicles())
            pending_bins[k] = pending
            if pending == 0:
                last_empty_s = now
            speeds = [libsumo.vehicle.getSpeed(v) for lane in zone for v in libsumo.lane.getLastStepVehicleIDs(lane)]
            if speeds:
                speed_sum[k] += statistics.fmean(speeds)
                speed_n[k] += 1
    collisions = libsumo.simulation.getCollidingVehiclesNumber()
    libsumo.close()
    shutil.rmtree(work, ignore_errors=True)

    exit_vph = [0.0] * len(demand)
    for t, _, _ in crossings:
        exit_vph[min(int((t - 1e-9) // BIN_S), len(demand) - 1)] += 3600.0 / BIN_S
    per_window = int(round(PEAK_WINDOW_S / BIN_S))
    free_bins = max(1, int(round(step_s / BIN_S)))
    broke = pending_bins[-1] > 0 and last_empty_s < end_s - BIN_S  # a queue stands at the end
    breakdown_s = last_empty_s if broke else None
    before = [  # (start bin, mean exit flow) of every window that ends before the breakdown
        (k, statistics.fmean(exit_vph[k : k + per_window]))
        for k in range(len(demand) - per_window + 1)
        if breakdown_s is not None and (k + per_window) * BIN_S <= breakdown_s + 1e-9
    ]
    peak_bin, peak_vph = max(before, key=lambda kv: kv[1]) if before else (None, None)
    discharge_from = None if breakdown_s is None else breakdown_s + SETTLE_S
    discharge = [] if discharge_from is None else [c for c in crossings if c[0] > discharge_from]
    discharge_vph = (
        len(discharge) / (end_s - discharge_from) * 3600.0
        if discharge_from is not None and discharge_from < end_s
        else None
    )

    def headways(t0: float, t1: float) -> list[float]:
        out = []
        for lane in range(len(loops)):
            times = [t for t, i, _ in crossings if i == lane and t0 < t <= t1]
            out.extend(b - a for a, b in zip(times, times[1:]))
        return out

    free = []
    for lane in range(len(loops)):
        mine = [(t, v) for t, i, v in crossings if i == lane]
        free.extend(v for (a, _), (b, v) in zip(mine, mine[1:]) if b - a >= FREE_HEADWAY_S)
    peak_headways = [] if peak_bin is None else headways(peak_bin * BIN_S, (peak_bin + per_window) * BIN_S)
    discharge_headways = [] if discharge_from is None else headways(discharge_from, end_s)
    return dict(
        seed=seed,
        breakdown_s=breakdown_s,
        demand_at_breakdown_vph=None
        if breakdown_s is None
        else demand[min(int(breakdown_s // BIN_S), len(demand) - 1)],
        peak_vph=peak_vph,
        peak_window_s=None if peak_bin is None else [peak_bin * BIN_S, (peak_bin + per_window) * BIN_S],
        discharge_vph=discharge_vph,
        drop_pct=None if peak_vph is None or discharge_vph is None else (peak_vph - discharge_vph) / peak_vph * 100.0,
        free_flow_speed_mps=statistics.fmean(free) if free else None,
        free_vehicles=len(free),
        # the mean speed on the zone's lanes during the free-flow step (FREE_VPH per exit lane)
        free_flow_approach_speed_mps=statistics.fmean(
            s / n for s, n in zip(speed_sum[:free_bins], speed_n[:free_bins]) if n
        ),
        headway_peak_mean_s=statistics.fmean(peak_headways) if peak_headways else None,
        headway_peak_median_s=statistics.median(peak_headways) if peak_headways else None,
        headway_discharge_mean_s=statistics.fmean(discharge_headways) if discharge_headways else None,
        headway_discharge_median_s=statistics.median(discharge_headways) if discharge_headways else None,
        teleported=len(teleported),
        colliding_vehicles_last_step=collisions,
        demand_vph=demand,
        exit_vph=exit_vph,
        approach_speed_mps=[s / n if n else None for s, n in zip(speed_sum, speed_n)],
        pending_end_of_bin=pending_bins,
        cpu_s=time.process_time() - cpu0,
        wall_s=time.perf_counter() - wall0,
    )


def _summary(values: list[float]) -> dict:
    return dict(
        mean=statistics.fmean(values),
        sd=statistics.stdev(values) if len(values) > 1 else 0.0,
        min=min(values),
        max=max(values),
        n=len(values),
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5, help="simulations per case (seeds 0..N-1)")
    p.add_argument("--warmup-s", type=float, default=120.0, help="simulated time before counting [s]")
    p.add_argument("--window-s", type=float, default=600.0, help="simulated counting window [s]")
    p.add_argument("--demand-vph", type=float, default=4000.0, help="total demand over every entry lane [veh/h]")
    p.add_argument(
        "--road",
        default="lane_drop",
        choices=["lane_drop", "lane_drop_3", "on_ramp", "bottleneck"],
        help="preset road (conf/road)",
    )
    p.add_argument("--jobs", type=int, default=1, help="simulations at a time (one process each)")
    p.add_argument(
        "--drivers",
        default=None,
        help="the humans' preset of conf/drivers (default krauss); given: the result is also one cell of "
        "--calibration-json",
    )
    p.add_argument("--step-s", type=float, default=300.0, help="breakdown run: simulated time per demand step [s]")
    p.add_argument("--hold-s", type=float, default=600.0, help="breakdown run: the overload held after the steps [s]")
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        help="the full result (default: results/bottleneck_capacity.json without --drivers, none with it)",
    )
    p.add_argument(
        "--calibration-json",
        type=Path,
        default=Path(__file__).resolve().parent / "results" / "drivers_calibration.json",
    )
    a = p.parse_args(argv)
    if a.json is None and a.drivers is None:
        a.json = Path(__file__).resolve().parent / "results" / "bottleneck_capacity.json"
    drivers = drivers_preset(a.drivers or "krauss")

    load_start = os.getloadavg()[0]
    print(
        f"drivers {drivers.name} ({drivers.car_follow_model} {drivers.params}), "
        f"road {a.road}, demand {a.demand_vph:g} veh/h, {a.seeds} seed(s), warm-up {a.warmup_s:g} s + window "
        f"{a.window_s:g} s simulated, E1 at {DETECTOR_POS_M:g} m down the exit; {a.jobs} job(s), cpus={os.cpu_count()} "
        f"load1={load_start:.2f}",
        flush=True,
    )
    jobs = [(case, seed) for case in CASES for seed in range(a.seeds)]
    # one process per simulation (max_tasks_per_child=1): libsumo runs one simulation per process
    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn"), max_tasks_per_child=1) as pool:
        futures = {
            job: pool.submit(
                measure_one,
                merging_share(a.road, job[0]),
                job[1],
                a.demand_vph,
                a.warmup_s,
                a.window_s,
                a.road,
                drivers,
            )
            for job in jobs
        }
        ramp_futures = [pool.submit(measure_ramp, seed, a.road, drivers, a.step_s, a.hold_s) for seed in range(a.seeds)]
        runs = {case: [] for case in CASES}
        for (case, seed), fut in futures.items():
            r = fut.result()
            runs[case].append(r)
            print(
                f"{case:<21} seed {seed}: {r['rate_vph']:6.0f} veh/h (halves {r['first_half_vph']:.0f} / "
                f"{r['second_half_vph']:.0f}), pending {r['pending_start']} -> {r['pending_end']}, lane-end wait "
                f"{r['lane_end_wait_share']:.2f}, halted R/L {r['halted_right_mean']:.1f}/{r['halted_left_mean']:.1f}, "
                f"speed R/L {r['speed_right_mean_mps']:.1f}/{r['speed_left_mean_mps']:.1f} m/s, merges "
                f"{r['merges']}, teleports {r['teleports_in_window']}, colliding "
                f"{r['colliding_vehicles_in_window']}  [{r['wall_s']:.1f} s wall]",
                flush=True,
            )
        ramps = []
        for seed, fut in enumerate(ramp_futures):
            r = fut.result()
            ramps.append(r)
            bd = "no breakdown" if r["breakdown_s"] is None else f"queue from {r['breakdown_s']:.0f} s"
            print(
                f"{'breakdown':<21} seed {seed}: {bd} (demand {r['demand_at_breakdown_vph'] or 0:.0f} veh/h), max "
                f"5-min flow before {r['peak_vph'] or 0:.0f} veh/h, queue discharge {r['discharge_vph'] or 0:.0f} "
                f"veh/h, drop {r['drop_pct'] or 0:.1f} %, free-flow speed {r['free_flow_speed_mps'] or 0:.1f} m/s, "
                f"mean headway {r['headway_peak_mean_s'] or 0:.2f} / {r['headway_discharge_mean_s'] or 0:.2f} s, "
                f"teleports {r['teleported']}  [{r['cpu_s']:.1f} s CPU]",
                flush=True,
            )

    cases = {}
    for case, rs in runs.items():
        mean = lambda key: statistics.fmean(r[key] for r in rs)  # noqa: E731
        cases[case] = dict(
            right_lane_share=merging_share(a.road, case),
            rate_vph=_summary([r["rate_vph"] for r in rs]),
            # the queue: pending insertions grow in every run (demand exceeds what enters)
            queue_stands=all(r["pending_end"] > r["pending_start"] for r in rs),
            pending_growth=statistics.fmean(r["pending_end"] - r["pending_start"] for r in rs),
            lane_end_wait_share=mean("lane_end_wait_share"),
            speed_right_mean_mps=mean("speed_right_mean_mps"),
            speed_left_mean_mps=mean("speed_left_mean_mps"),
            merged_share=sum(r["merges"] for r in rs) / max(1, sum(r["count"] for r in rs)),
            merge_position_median_m=(
                statistics.median(r["merge_position_quartiles_m"][1] for r in rs)
                if all(r["merge_position_quartiles_m"] for r in rs)
                else None
            ),
            teleports_in_window=sum(r["teleports_in_window"] for r in rs),
            colliding_vehicles_in_window=sum(r["colliding_vehicles_in_window"] for r in rs),
            runs=rs,
        )
    capacity = cases["merge"]["rate_vph"]
    levels = {f"{f:.1f}x": int(round(capacity["mean"] * f / 10.0)) * 10 for f in LEVELS}
    queue_stands = cases["merge"]["queue_stands"]
    load_end = os.getloadavg()[0]

    print(f"\nload average {load_start:.2f} -> {load_end:.2f}")
    print(
        "| case | right-lane share | veh/h mean | sd | min-max | pending growth | lane-end wait share | "
        "approach speed R / L [m/s] | merged share | median merge at [m] | teleports |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for case, c in cases.items():
        s, m = c["rate_vph"], c["merge_position_median_m"]
        print(
            f"| {case} | {c['right_lane_share']:g} | {s['mean']:.0f} | {s['sd']:.0f} | {s['min']:.0f}-{s['max']:.0f} | "
            f"{c['pending_growth']:.0f} | {c['lane_end_wait_share']:.2f} | {c['speed_right_mean_mps']:.1f} / "
            f"{c['speed_left_mean_mps']:.1f} | {c['merged_share']:.2f} | {'-' if m is None else f'{m:.0f}'} | "
            f"{c['teleports_in_window']} |"
        )
    print(
        f"\ncapacity {capacity['mean']:.0f} +- {capacity['sd']:.0f} veh/h (sd over {capacity['n']} seeds; queue "
        f"stands: {'yes' if queue_stands else 'NO'}); contrast, all demand on the continuing lane: "
        f"{cases['continuing_lane_only']['rate_vph']['mean']:.0f} veh/h; suggested demand levels "
        + ", ".join(f"{k} {v} veh/h" for k, v in levels.items())
    )
    breakdown = _breakdown(ramps, capacity)
    if breakdown["drop_pct"] is not None:
        b = breakdown
        print(
            f"\nbreakdown ({b['broke_down']} runs): max flow held before {b['max_pre_breakdown_vph']['mean']:.0f} veh/h, "
            f"queue discharge {b['queue_discharge_vph']['mean']:.0f} veh/h: drop {b['drop_pct']['mean']:.1f} % "
            f"({b['drop_vs_stationary_pct']:.1f} % below it at the constant overload)\n"
            "| drivers | road | max flow before breakdown [veh/h] | queue discharge [veh/h] | drop [%] | "
            "discharge at constant overload [veh/h] | free-flow speed approach / exit [m/s] | mean headway "
            "before / after [s] | seeds | CPU [s] |\n|---|---|---|---|---|---|---|---|---|---|\n"
            f"| {drivers.name} | {a.road} | {b['max_pre_breakdown_vph']['mean']:.0f} | "
            f"{b['queue_discharge_vph']['mean']:.0f} | {b['drop_pct']['mean']:.1f} (sd {b['drop_pct']['sd']:.1f}) | "
            f"{capacity['mean']:.0f} | {b['free_flow_approach_speed_mps']['mean']:.1f} / "
            f"{b['free_flow_speed_mps']['mean']:.1f} | {b['headway_pre_breakdown_s']['mean']:.2f} / "
            f"{b['headway_discharge_s']['mean']:.2f} | {a.seeds} | {b['cpu_s'] + sum(r['cpu_s'] for rs in runs.values() for r in rs):.0f} |"
        )
    else:
        print(f"\nbreakdown: the queue did not stand in every run ({breakdown['broke_down']}): no drop")

    config = dict(
        road=a.road,
        demand_vph=a.demand_vph,
        seeds=a.seeds,
        warmup_s=a.warmup_s,
        window_s=a.window_s,
        detector_pos_m=DETECTOR_POS_M,
        av_share=0.0,
        flow_jitter=0.0,
        sumo_version=runs["merge"][0]["sumo_version"],
        cpus=os.cpu_count(),
        drivers=dataclasses.asdict(drivers),
        step_s=a.step_s,
        hold_s=a.hold_s,
    )
    result = dict(
        config=config,
        capacity_vph=capacity,
        suggested_levels_vph=levels,
        queue_stands=queue_stands,
        cases=cases,
        breakdown=breakdown,
        load_average_start=load_start,
        load_average_end=load_end,
    )
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {a.json}")
    if a.drivers is not None:
        _write_cell(a.calibration_json, drivers, a.road, config, capacity, breakdown, runs)
        print(f"wrote {drivers.name}/{a.road} into {a.calibration_json}")


#: the field's capacity drop, beside which the calibration is read (docs/results/drivers.md)
FIELD_DROP = {
    "Hall & Agyemang-Duah (1991)": "queue discharge ~6 % below the pre-breakdown maximum flow",
    "Cassidy & Bertini (1999)": "queue discharge can be 10 % lower than the flow before the queue formed",
}
_SERIES = ("demand_vph", "exit_vph", "approach_speed_mps", "pending_end_of_bin")


def _breakdown(ramps: list[dict], capacity: dict) -> dict:
    """The breakdown runs summarised: the drop per run, its mean; None where no queue stood."""
    broke = [r for r in ramps if r["drop_pct"] is not None]
    out = dict(
        broke_down=f"{len(broke)}/{len(ramps)}",
        cpu_s=sum(r["cpu_s"] for r in ramps),
        runs=ramps,
        drop_pct=None,
    )
    if not broke:
        return out
    peak = _summary([r["peak_vph"] for r in broke])
    out.update(
        max_pre_breakdown_vph=peak,
        queue_discharge_vph=_summary([r["discharge_vph"] for r in broke]),
        drop_pct=_summary([r["drop_pct"] for r in broke]),
        drop_vs_stationary_pct=(peak["mean"] - capacity["mean"]) / peak["mean"] * 100.0,
        demand_at_breakdown_vph=_summary([r["demand_at_breakdown_vph"] for r in broke]),
        free_flow_speed_mps=_summary([r["free_flow_speed_mps"] for r in broke if r["free_flow_speed_mps"]]),
        free_flow_approach_speed_mps=_summary([r["free_flow_approach_speed_mps"] for r in broke]),
        headway_pre_breakdown_s=_summary([r["headway_peak_mean_s"] for r in broke if r["headway_peak_mean_s"]]),
        headway_discharge_s=_summary([r["headway_discharge_mean_s"] for r in broke if r["headway_discharge_mean_s"]]),
        headway_pre_breakdown_median_s=_summary(
            [r["headway_peak_median_s"] for r in broke if r["headway_peak_median_s"]]
        ),
        headway_discharge_median_s=_summary(
            [r["headway_discharge_median_s"] for r in broke if r["headway_discharge_median_s"]]
        ),
    )
    return out


def _write_cell(path: Path, drivers, road: str, config: dict, capacity: dict, breakdown: dict, runs: dict) -> None:
    """One (drivers, road) cell of the calibration file, the others kept (minute series left out)."""
    table = json.loads(path.read_text()) if path.is_file() else {}
    table["field"] = FIELD_DROP
    cell = {k: v for k, v in breakdown.items() if k != "runs"}
    cell["runs"] = [{k: v for k, v in r.items() if k not in _SERIES} for r in breakdown["runs"]]
    cell.update(
        drivers=dataclasses.asdict(drivers),
        road=road,
        queue_discharge_constant_overload_vph=capacity,
        cpu_s_total=breakdown["cpu_s"] + sum(r["cpu_s"] for rs in runs.values() for r in rs),
        config={k: v for k, v in config.items() if k != "drivers"},
    )
    table.setdefault("cells", {})[f"{drivers.name}/{road}"] = cell
    table["cells"] = dict(sorted(table["cells"].items()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(table, indent=2) + "\n")


if __name__ == "__main__":
    main()
