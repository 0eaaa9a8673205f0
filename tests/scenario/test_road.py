"""The Road read from SUMO networks: ending and joining lanes, merge points, sides, the route
coordinate s (lane lengths, never x / y), and merges / move-overs executed in SUMO."""

from __future__ import annotations

import numpy as np
import pytest
import sumolib
import torch
from tensordict.nn import TensorDictModule

from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.scenario import PRESET_ROUTES, build_road, preset_network
from merge_rl.scenario.network import _connections, _edges, _nodes, build_plain


def _road(preset: str):
    return build_road(preset_network(preset), PRESET_ROUTES[preset])


def test_lane_drop_right_lane_ends_at_300_m_and_merges_left():
    road = _road("lane_drop")
    a0, a1, d0 = road.lanes["approach_0"], road.lanes["approach_1"], road.lanes["downstream_0"]
    assert (a0.kind, a1.kind, d0.kind) == ("ends", "continues", "continues")
    assert road.merge_points == (300.0,) and road.approach_length_m == 300.0 and road.length_m == 800.0
    assert a0.merging and not a1.merging and not d0.merging
    assert (a0.merge_dir, a1.move_dir) == (1, 0)  # merge left; nowhere to move over to
    assert (a0.lateral, a1.lateral, d0.lateral) == (0, 1, 1)
    assert d0.s0 == 300.0 and a0.in_zone and a1.in_zone and not d0.in_zone
    assert road.entry_lanes == ((0, 0, True), (0, 1, False))


def test_three_lane_drop_lets_the_middle_lane_move_over():
    road = _road("lane_drop_3")
    assert road.lanes["approach_0"].kind == "ends" and road.lanes["approach_0"].merge_dir == 1
    assert road.lanes["approach_1"].move_dir == 1  # away from the ending lane, into lane 2
    assert road.lanes["approach_2"].move_dir == 0
    assert [road.lanes[f"downstream_{i}"].lateral for i in (0, 1)] == [1, 2]


def test_on_ramp_acceleration_lane_ends_and_the_motorway_moves_over():
    road = _road("on_ramp")
    net = sumolib.net.readNet(road.net_file, withInternal=True)
    accel, ramp = road.lanes["accel_0"], road.lanes["ramp_0"]
    assert accel.kind == "ends" and accel.merge_dir == 1
    assert ramp.merging and ramp.merge_dir == 0  # no lane beside it on the ramp: it merges on the acceleration lane
    assert ramp.merge_s == accel.merge_s == road.merge_points[0]
    assert road.merge_points[0] == pytest.approx(accel.s0 + net.getLane("accel_0").getLength())
    assert road.lanes["motorway_0"].move_dir == 1 and road.lanes["accel_1"].move_dir == 1  # room on the left
    assert road.lanes["motorway_1"].move_dir == 0
    assert road.lanes["accel_1"].lateral == road.lanes["motorway_0"].lateral == accel.lateral + 1
    assert road.route_shares == pytest.approx((2 / 3, 1 / 3))  # by entry lanes
    # the ramp's coordinate: its lane length before the junction, aligned on the shared acceleration lane
    ramp_len = net.getLane("ramp_0").getLength()
    via = net.getLane("ramp_0").getOutgoing()[0].getViaLaneID()
    assert ramp.s0 + ramp_len + net.getLane(via).getLength() == pytest.approx(accel.s0, abs=0.02)


def test_a_bend_is_measured_along_the_lanes_not_in_x(tmp_path, monkeypatch):
    monkeypatch.setenv("MERGE_RL_CACHE", str(tmp_path))
    xml = {
        "nod": _nodes(("entry", 0, 0, ""), ("merge", 200, 150, ' radius="0"'), ("exit", 500, 150, "")),
        "edg": _edges(25.0, ("approach", "entry", "merge", 2), ("downstream", "merge", "exit", 1)).replace(
            'id="approach" from="entry" to="merge" numLanes="2"',
            'id="approach" from="entry" to="merge" numLanes="2" shape="0,0 200,0 200,150"',
        ),
        "con": _connections(("approach", "downstream", 1, 0)),
    }
    net_file = build_plain(xml, "curved")
    net = sumolib.net.readNet(str(net_file))
    lengths = [net.getLane(f"approach_{i}").getLength() for i in (0, 1)]
    road = build_road(net_file, [["approach", "downstream"]])
    assert road.merge_points[0] == pytest.approx(np.mean(lengths)) and road.merge_points[0] > 300.0  # x is 200
    lane = road.lanes["approach_0"]
    assert road.s("approach_0", lengths[0]) == pytest.approx(road.merge_points[0])  # the lane's end is the merge
    assert lane.scale == pytest.approx(np.mean(lengths) / lengths[0])
    # on SUMO: an AV's distance to the merge point is the merge point's s minus its own, from its lane position
    env = compose([f"road.net_file={net_file}", "env.episode_s=60", "env.av_share=1.0", "env.demand=high"]).env
    from merge_rl.envs import MergeEnv

    menv = MergeEnv(env)
    try:
        menv.set_seed(0)
        td = menv.reset()
        checked = 0
        for _ in range(20):
            td["agents", "action"] = torch.zeros(menv.n_slots, dtype=torch.long)
            td = menv.step(td)["next"]
            api = menv.session.api
            for slot, vid in menv.slots.occupied():
                lid, pos = api.vehicle.getLaneID(vid), api.vehicle.getLanePosition(vid)
                want = (road.merge_points[0] - road.s(lid, pos)) / road.approach_length_m
                assert float(td["agents", "ego"][slot, 1]) == pytest.approx(min(max(want, 0.0), 1.0), abs=1e-5)
                checked += 1
        assert checked > 10
    finally:
        menv.close()


def test_a_junction_merge_is_a_joining_lane(tmp_path, monkeypatch):
    monkeypatch.setenv("MERGE_RL_CACHE", str(tmp_path))
    xml = {
        "nod": _nodes(
            ("entry", 0, 0, ""), ("ramp_entry", 100, -40, ""), ("join", 300, 0, ' radius="0"'), ("exit", 800, 0, "")
        ),
        "edg": _edges(
            25.0, ("motorway", "entry", "join", 2), ("ramp", "ramp_entry", "join", 1), ("downstream", "join", "exit", 2)
        ),
        "con": _connections(
            ("motorway", "downstream", 0, 0), ("motorway", "downstream", 1, 1), ("ramp", "downstream", 0, 0)
        ),
    }
    road = build_road(build_plain(xml, "junction"), [["motorway", "downstream"], ["ramp", "downstream"]])
    ramp, main0 = road.lanes["ramp_0"], road.lanes["motorway_0"]
    assert ramp.kind == "joins" and ramp.merging and main0.kind == "continues" and not main0.merging
    assert road.merge_points == (road.lanes["downstream_0"].s0,)
    assert ramp.lateral == main0.lateral - 1 and main0.move_dir == 1  # from the right; room to move left
    assert not road.merge_sections  # nothing to change lanes for: the junction merges


BAD_ROADS = [
    (["road.routes=[[approach,nowhere]]"], "road.routes[0] names edge 'nowhere', which is not in the network"),
    (["road.routes=[[downstream,approach]]"], "road.routes[0] is not connected"),
    (
        ["road.preset=on_ramp", "road.routes=[[motorway,accel,downstream],[ramp,accel]]"],
        "has no lane that ends or joins",  # the ramp's vehicles arrive on the acceleration lane
    ),
    (["road.preset=on_ramp", "road.route_shares=[1.0]"], "road.route_shares has 1 entries for 2 routes"),
    (["road.preset=on_ramp", "road.routes=[[motorway,accel,downstream],[ramp]]"], "road.routes[1] shares no edge"),
    (["road.approach_length_m=30"], "env.action_interval_s must be <= 1.2 s"),
]


@pytest.mark.parametrize("overrides,expected", BAD_ROADS, ids=lambda v: v[0] if isinstance(v, list) else None)
def test_a_bad_road_is_refused_in_one_line_before_sumo_starts(overrides, expected):
    with pytest.raises(ConfigError) as info:
        compose(overrides)
    assert expected in str(info.value) and "\n" not in str(info.value), str(info.value)


class _AlwaysChange(torch.nn.Module):
    def forward(self, action_mask):
        return action_mask[..., 1].long()  # the lane change wherever it is legal


def test_on_ramp_merges_and_move_overs_happen_in_sumo_where_the_masks_allow(make_env):
    env = make_env(
        ["road=on_ramp", "scenario=cooperative", "env.av_share=1.0", "env.demand=medium", "env.episode_s=150"]
    )
    road = env.road
    env.set_seed(2)
    policy = TensorDictModule(_AlwaysChange(), in_keys=[("agents", "action_mask")], out_keys=[("agents", "action")])
    td = env.reset()
    api = None
    seen_legal, moved_over, merged = set(), 0, 0
    lane_of: dict[str, str] = {}
    for _ in range(90):
        td = policy(td)
        api = env.session.api
        for slot, vid in env.slots.occupied():
            lid = api.vehicle.getLaneID(vid)
            legal = bool(td["agents", "action_mask"][slot, 1])
            lane = road.lanes[lid]
            want = (lane.merging and lane.merge_dir != 0) or (not lane.merging and lane.move_dir != 0)
            assert legal == want, (vid, lid)
            if legal:
                seen_legal.add(lane.id)
            lane_of[vid] = lid
        td = env.step(td)["next"]
        for vid, before in list(lane_of.items()):
            try:
                now = api.vehicle.getLaneID(vid)
            except Exception:  # noqa: BLE001 - arrived
                continue
            if before == "accel_0" and now in ("accel_1", "downstream_0"):
                merged += 1
            if before == "accel_1" and now == "accel_2":
                moved_over += 1
        lane_of.clear()
    assert {"accel_0", "accel_1", "motorway_0"} <= seen_legal
    assert "motorway_1" not in seen_legal and "ramp_0" not in seen_legal
    assert merged > 0 and moved_over > 0


def test_a_network_netconvert_drew_itself_with_sidewalks_runs_from_its_file_and_routes(tmp_path):
    """No connection file (netconvert guesses them) and a sidewalk on every edge (lane 0 is not a car's)."""
    import subprocess

    from merge_rl.envs import MergeEnv
    from merge_rl.envs.merge_env import metrics_dict
    from merge_rl.policies import make_rule_policy
    from merge_rl.scenario.network import on_ramp_xml, sumo_binary

    xml = on_ramp_xml()
    for ext in ("nod", "edg"):
        (tmp_path / f"r.{ext}.xml").write_text(xml[ext])
    net = tmp_path / "r.net.xml"
    subprocess.run(
        [
            sumo_binary("netconvert"),
            "--node-files",
            str(tmp_path / "r.nod.xml"),
            "--edge-files",
            str(tmp_path / "r.edg.xml"),
            "--sidewalks.guess",
            "true",
            "--sidewalks.guess.max-speed",
            "30",
            "--output-file",
            str(net),
            "--no-warnings",
            "true",
        ],
        check=True,
        capture_output=True,
    )
    routes = "[[motorway,accel,downstream],[ramp,accel,downstream]]"
    cfg = compose([f"road.net_file={net}", f"road.routes={routes}", "scenario=cooperative", "env.episode_s=60"])
    road = cfg.env.road_model
    assert road.lanes["accel_1"].kind == "ends" and road.lanes["accel_1"].lateral == 0  # lane 0 is the sidewalk
    assert "accel_0" not in road.lanes and len(road.entry_lanes) == 3
    env = MergeEnv(cfg.env)
    try:
        env.set_seed(0)
        m = metrics_dict(env.rollout(40, make_rule_policy("always_merge"))["next", "metrics"])
        assert m["departed"].sum() > 20 and m["merges"].sum() > 0 and m["agents"].max() > 0
    finally:
        env.close()


def test_an_openstreetmap_on_ramp_runs_from_its_file_and_routes(tmp_path):
    """A motorway with an on-ramp as OpenStreetMap draws it (ways, lanes tags), imported by netconvert:
    edge ids are the OSM way ids, lanes allow every road vehicle class, the ramp's acceleration lane
    is the right lane of a three-lane way that drops to two."""
    import subprocess
    from pathlib import Path

    from merge_rl.evaluation.evaluate import evaluate
    from merge_rl.scenario.network import sumo_binary

    osm = Path(__file__).parents[1] / "data" / "osm_on_ramp.osm"
    net = tmp_path / "osm.net.xml"
    subprocess.run(
        [sumo_binary("netconvert"), "--osm-files", str(osm), "-o", str(net), "--no-warnings", "true"],
        check=True,
        capture_output=True,
    )
    routes = "[[100,101,102],[103,101,102]]"
    road = compose([f"road.net_file={net}", f"road.routes={routes}"]).env.road_model
    assert road.lanes["101_0"].kind == "ends" and road.lanes["101_0"].merge_dir == 1
    assert road.lanes["103_0"].merging and road.lanes["101_1"].move_dir == 1
    rows = evaluate(
        [
            f"road.net_file={net}",
            f"road.routes={routes}",
            "scenario=cooperative",
            "policies=[lc2013,always_merge,courtesy]",
            "seeds=[1000]",
            "demand=[medium]",
            "env.episode_s=120",
            f"out_dir={tmp_path / 'eval'}",
        ]
    )
    assert all(r["vehicles_arrived"] > 20 and r["collisions"] == 0 for r in rows)
    assert all(r["merge_success_rate"] > 0.9 for r in rows)
