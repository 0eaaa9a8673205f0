"""Bottleneck capacity: the discharge rate (veh/h) of the merge, measured downstream of a standing queue.

    python experiments/bottleneck_capacity.py [--seeds 5] [--warmup-s 120] [--window-s 600]
                                              [--demand-vph 4000] [--road lane_drop] [--jobs 1] [--json PATH]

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

For contrast, the same demand all on the continuing lane (``right_lane_share=0``): no merge, and
the rate is the arrival limit of a single inserting lane (SUMO's insertion at ``departSpeed=max``
needs a larger gap than car-following at capacity), which is not the road's capacity.

Each simulation runs in its own spawned process (libsumo allows one simulation per process), with
the env's SUMO options (``merge_rl.envs.sumo_session.sumo_command``, restated here so that a
measuring process does not import torch), ``--jobs`` at a time. Results go to
``experiments/results/bottleneck_capacity.json``; CI runs the plumbing on a tiny budget
(``tests/test_benchmarks.py``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

DETECTOR_POS_M = 100.0  # E1 position on each lane of the exit edge, metres past its start (lane_drop: the merge point)
LANE_END_M = 10.0  # "at the lane end": within this distance of the end of the ending lane ...
WAITING_MPS = 0.5  # ... and slower than this (the env's stuck_distance_m / stuck_speed_mps)
CASES = {  # name -> share of the demand entering on the ending lane
    "merge": 0.5,  # both lanes feed the merge: the bottleneck capacity
    "continuing_lane_only": 0.0,  # contrast: one inserting lane, no merge (the insertion limit)
}
LEVELS = (0.8, 1.0, 1.2)


def measure_one(
    right_lane_share: float, seed: int, demand_vph: float, warmup_s: float, window_s: float, preset: str = "lane_drop"
) -> dict:
    """One simulation (in a fresh process): vehicles past the E1s in the window, and the queue's state."""
    import libsumo

    from merge_rl.config import EnvConfig, RoadConfig
    from merge_rl.scenario import DemandSpec, sumo_binary, write_routes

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
    routes = write_routes(spec, seed, work / "routes.rou.xml", road)
    # one E1 per lane of the exit edge, DETECTOR_POS_M past its start (the whole discharge crosses them)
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
    dt = ec.step_length_s
    libsumo.start(
        [
            sumo_binary(),
            "--net-file",
            road.net_file,
            "--route-files",
            str(routes),
            "--additional-files",
            str(additional),
            "--step-length",
            str(dt),
            "--time-to-teleport",
            str(ec.time_to_teleport_s),
            "--collision.mingap-factor",
            "0",
            "--collision.action",
            getattr(ec.collision_action, "value", ec.collision_action),
            "--collision.check-junctions",
            "true",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--duration-log.disable",
            "true",
            "--seed",
            str(seed),
        ]
    )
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
    wall0 = time.perf_counter()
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
    wall = time.perf_counter() - wall0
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
        sumo_version=version,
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
        "--road", default="lane_drop", choices=["lane_drop", "lane_drop_3", "on_ramp"], help="preset road (conf/road)"
    )
    p.add_argument("--jobs", type=int, default=1, help="simulations at a time (one process each)")
    p.add_argument(
        "--json", type=Path, default=Path(__file__).resolve().parent / "results" / "bottleneck_capacity.json"
    )
    a = p.parse_args(argv)

    load_start = os.getloadavg()[0]
    print(
        f"road {a.road}, demand {a.demand_vph:g} veh/h, {a.seeds} seed(s), warm-up {a.warmup_s:g} s + window "
        f"{a.window_s:g} s simulated, E1 at {DETECTOR_POS_M:g} m down the exit; {a.jobs} job(s), cpus={os.cpu_count()} "
        f"load1={load_start:.2f}",
        flush=True,
    )
    jobs = [(case, seed) for case in CASES for seed in range(a.seeds)]
    # one process per simulation (max_tasks_per_child=1): libsumo runs one simulation per process
    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn"), max_tasks_per_child=1) as pool:
        futures = {
            job: pool.submit(measure_one, CASES[job[0]], job[1], a.demand_vph, a.warmup_s, a.window_s, a.road)
            for job in jobs
        }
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

    cases = {}
    for case, rs in runs.items():
        mean = lambda key: statistics.fmean(r[key] for r in rs)  # noqa: E731
        cases[case] = dict(
            right_lane_share=CASES[case],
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
    )
    result = dict(
        config=config,
        capacity_vph=capacity,
        suggested_levels_vph=levels,
        queue_stands=queue_stands,
        cases=cases,
        load_average_start=load_start,
        load_average_end=load_end,
    )
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
