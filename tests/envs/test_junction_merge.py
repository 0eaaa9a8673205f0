"""A ramp that joins the motorway at a priority junction with no acceleration lane, at a demand that
blocks it: the env's merge counts match what SUMO did. SUMO lets (almost) no ramp vehicle on: they
queue at the stop line, wait to be inserted behind the queue, or get on only by teleporting after
``env.time_to_teleport_s``; none of those is a merge, and the queue stands where SUMO stops it (at the
junction's stop line, before the merge point that lies past the junction)."""

from __future__ import annotations

import torch

from merge_rl.envs import MergeEnv
from merge_rl.envs.merge_env import metrics_dict, standing_queue
from merge_rl.evaluation.evaluate import compose_eval, policy_env
from merge_rl.evaluation.summary import episode_summary
from merge_rl.scenario.generate import road_xml
from merge_rl.scenario.network import build_plain

JUNCTION = {
    "layout": "junction",
    "through_lanes": 4,
    "speed_mps": 25.0,
    "merge_section_m": 100.0,
    "approach_m": 400.0,
    "downstream_m": 500.0,
    "curve_radius_m": None,
    "curve_left": False,
    "junction_radius_m": 8.0,
    "spread": "right",
    "lane_width_m": 3.2,
    "exit": False,
    "ramp_lanes": 1,
    "ramp_m": 200.0,
}


def _blocked_junction_env() -> MergeEnv:
    xml, routes = road_xml(JUNCTION)
    net = build_plain(xml, "junction_blocked")
    rs = "[" + ",".join("[" + ",".join(r) + "]" for r in routes) + "]"
    cfg = compose_eval(
        [f"road.net_file={net}", f"road.routes={rs}", "road.route_flows_vph=[4000,300]", "env.episode_s=240"]
    )
    return MergeEnv(policy_env("lc2013", "medium", cfg.env))


class _SumoView:
    """What SUMO itself says at each decision step: the ramp's vehicles, the motorway's ramp vehicles, the pending."""

    def __init__(self) -> None:
        self.drove_on: set[str] = set()  # ramp vehicles seen on the road past the junction, never teleported
        self.teleported: set[str] = set()
        self.last: dict = {}

    def __call__(self, env, td=None) -> None:
        session, api = env.session, env.session.api
        if not getattr(session, "_viewed", False):  # every SUMO step's teleports, as SUMO lists them
            advance = session.advance

            def advance_and_record(n: int):
                ev = advance(n)
                self.teleported.update(ev.teleported)
                return ev

            session.advance, session._viewed = advance_and_record, True
        ramp_ids = [v for v in api.vehicle.getIDList() if api.vehicle.getRouteID(v) == "route1"]
        for v in ramp_ids:
            if api.vehicle.getRoadID(v) == "downstream" and v not in self.teleported:
                self.drove_on.add(v)
        on_ramp = [v for v in ramp_ids if api.vehicle.getLaneID(v).startswith(("ramp_", ":join"))]
        self.last = {
            "on_ramp": len(on_ramp),
            "halted_on_ramp": sum(1 for v in on_ramp if api.vehicle.getSpeed(v) < 0.1),
            "pending_ramp": sum(
                1 for v in api.simulation.getPendingVehicles() if api.vehicle.getRouteID(v) == "route1"
            ),
        }


def test_a_blocked_junction_merge_counts_what_sumo_did():
    env = _blocked_junction_env()
    view = _SumoView()
    try:
        env.set_seed(1000)
        with torch.no_grad():
            r = env.rollout(10**6, break_when_any_done=True, callback=view)
        row = episode_summary(r["next", "metrics"], env.config.episode_s)
        m = metrics_dict(r["next", "metrics"])
    finally:
        env.close()
    merged = m["merges"].sum().item()
    assert merged == len(view.drove_on) <= 2  # SUMO let (almost) nobody on by driving
    # the standing queue at the junction's stop line, as SUMO holds it
    assert view.last["halted_on_ramp"] <= row["stuck_at_end"] <= view.last["on_ramp"]
    assert row["stuck_at_end"] >= 5
    assert row["waiting_to_merge_at_end"] == view.last["pending_ramp"]
    failed = m["merge_failures"].sum().item()
    assert failed >= len(
        view.teleported
    )  # a ramp vehicle that teleported did not merge (no HDV on the motorway teleports)
    assert row["merge_success_rate"] == merged / (
        merged + failed + row["stuck_at_end"] + row["waiting_to_merge_at_end"]
    )
    assert row["merge_success_rate"] < 0.3  # it was 1.000 while the queue stood 16 m before the merge point


def test_the_standing_queue_is_a_chain_from_the_stop_line():
    class Road:  # the arrays standing_queue reads, for five vehicles on one merging lane (stop line at 100 m)
        merging = torch.tensor([True] * 5).numpy()
        speed = torch.tensor([0.0, 0.0, 0.2, 0.0, 3.0]).numpy()
        x = torch.tensor([97.0, 90.0, 83.0, 50.0, 40.0]).numpy()  # 50 m: halted, but 33 m behind the queue
        lane = torch.tensor([0, 0, 0, 0, 0]).numpy()
        stop_s = torch.tensor([100.0] * 5, dtype=torch.float64).numpy()

    assert standing_queue(Road, 0.5, 10.0) == 3
    Road.x = Road.x - 20.0  # the head 23 m before the line: no queue stands at it
    assert standing_queue(Road, 0.5, 10.0) == 0
