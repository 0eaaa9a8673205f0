"""Roads with merges in stages, exits and diverging routes, each drawn with netconvert and driven
in SUMO by every rule: lanes that merge into a lane that merges later, lanes no route reaches,
lanes that leave the routes (exits, not merges) and routes that leave at an off-ramp."""

from __future__ import annotations

from pathlib import Path

import pytest

from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.scenario import build_road
from merge_rl.scenario.network import _connections, _edges, _nodes, build_plain

MERGE_RULES = "[lc2013,always_merge,zipper,gap_acceptance,random,keep_lane]"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MERGE_RL_CACHE", str(tmp_path / "cache"))


def _rows(tmp_path, net, routes: str, *extra: str, policies: str = MERGE_RULES, episode_s: int = 90):
    from merge_rl.evaluation.evaluate import evaluate

    return evaluate(
        [
            f"road.net_file={net}",
            f"road.routes={routes}",
            f"policies={policies}",
            "seeds=[1000]",
            "demand=[high]",
            f"env.episode_s={episode_s}",
            "env.av_share=0.5",
            f"out_dir={tmp_path / 'eval'}",
            *extra,
        ]
    )


def _safe(rows) -> dict:
    by = {r["policy"]: r for r in rows}
    assert all(r["collisions"] == 0 and r["vehicles_arrived"] > 10 for r in rows), rows
    return by


def two_stage_ramp() -> dict[str, str]:
    """A two-lane ramp whose right lane ends after 200 m (the ramp narrows to one lane), then a
    one-lane ramp into an acceleration lane of 200 m beside a two-lane motorway."""
    return {
        "nod": _nodes(
            ("entry", 0, 0, ""),
            ("ramp_entry", 0, -40, ""),
            ("narrow", 200, -40, ' radius="0"'),
            ("join", 400, 0, ' radius="0"'),
            ("accel_end", 600, 0, ' radius="0"'),
            ("exit", 1000, 0, ""),
        ),
        "edg": _edges(
            25.0,
            ("motorway", "entry", "join", 2),
            ("ramp2", "ramp_entry", "narrow", 2),
            ("ramp1", "narrow", "join", 1),
            ("accel", "join", "accel_end", 3),
            ("downstream", "accel_end", "exit", 2),
        ),
        "con": _connections(
            ("ramp2", "ramp1", 1, 0),
            ("ramp1", "accel", 0, 0),
            ("motorway", "accel", 0, 1),
            ("motorway", "accel", 1, 2),
            ("accel", "downstream", 1, 0),
            ("accel", "downstream", 2, 1),
        ),
    }


RAMP_ROUTES = "[[motorway,accel,downstream],[ramp2,ramp1,accel,downstream]]"


def test_a_two_lane_ramp_narrowing_to_one_merges_in_two_stages(tmp_path):
    net = build_plain(two_stage_ramp(), "two_stage")
    road = build_road(net, [["motorway", "accel", "downstream"], ["ramp2", "ramp1", "accel", "downstream"]])
    r0, r1, accel = road.lanes["ramp2_0"], road.lanes["ramp2_1"], road.lanes["accel_0"]
    assert r0.kind == "ends" and r0.merge_dir == 1  # into the ramp's other lane, which merges later
    assert r1.merging and r1.merge_dir == 0 and r1.merge_s == accel.merge_s  # nothing beside it but r0
    assert r0.merge_s == pytest.approx(200.0) and accel.merge_s > r0.merge_s
    assert road.merge_points == pytest.approx((r0.merge_s, accel.merge_s))
    assert road.merge_sections["ramp2_0"] == pytest.approx(r0.length) and road.merge_sections["accel_0"] > 150
    by = _safe(_rows(tmp_path, net, RAMP_ROUTES, "road.route_shares=[0.6,0.4]"))
    for name in ("lc2013", "always_merge", "zipper", "gap_acceptance"):
        assert by[name]["merge_success_rate"] > 0.95, (name, by[name])
    assert by["keep_lane"]["merge_success_rate"] < by["always_merge"]["merge_success_rate"]


def test_a_lane_ending_beside_one_that_merges_at_the_same_point_is_refused_naming_it(tmp_path):
    """A two-lane ramp whose right lane ends where its left lane joins the motorway's right lane,
    through a zero-length connection: the left lane merges as soon as the right one ends."""
    import xml.etree.ElementTree as ET

    xml = {
        "nod": _nodes(
            ("ramp_entry", 0, 0, ""), ("entry", 0, 80, ""), ("join", 300, 0, ' radius="0"'), ("exit", 800, 0, "")
        ),
        "edg": _edges(
            25.0, ("ramp", "ramp_entry", "join", 2), ("motorway", "entry", "join", 3), ("downstream", "join", "exit", 3)
        ),
        "con": _connections(*(("motorway", "downstream", i, i) for i in range(3)), ("ramp", "downstream", 1, 0)),
    }
    tree = ET.parse(build_plain(xml, "nowhere"))
    via = next(c.get("via") for c in tree.getroot().iter("connection") if c.get("from") == "ramp")
    next(x for x in tree.getroot().iter("lane") if x.get("id") == via).set("length", "0.10")
    net = tmp_path / "nowhere.net.xml"
    tree.write(net)
    with pytest.raises(ConfigError) as info:
        compose([f"road.net_file={net}", "road.routes=[[motorway,downstream],[ramp,downstream]]"])
    msg = str(info.value)
    assert "lane 'ramp_0' ending" in msg and "nowhere to merge" in msg and "\n" not in msg, msg
    assert "action_interval_s" not in msg


def lane_drop_421() -> dict[str, str]:
    """Four lanes whose two right ones end after 300 m, two lanes whose right one ends 200 m on, one lane."""
    return {
        "nod": _nodes(
            ("entry", 0, 0, ""), ("a", 300, 0, ' radius="0"'), ("b", 500, 0, ' radius="0"'), ("exit", 900, 0, "")
        ),
        "edg": _edges(25.0, ("four", "entry", "a", 4), ("two", "a", "b", 2), ("one", "b", "exit", 1)),
        "con": _connections(("four", "two", 2, 0), ("four", "two", 3, 1), ("two", "one", 1, 0)),
    }


def test_a_four_two_one_lane_drop_merges_each_lane_toward_the_next_inward(tmp_path):
    net = build_plain(lane_drop_421(), "drop421")
    road = build_road(net, [["four", "two", "one"]])
    lanes = road.lanes
    assert [lanes[f"four_{i}"].kind for i in range(4)] == ["ends", "ends", "continues", "continues"]
    assert [lanes[f"four_{i}"].merge_dir for i in range(4)] == [1, 1, 1, 0]
    assert [lanes[f"four_{i}"].merging for i in range(4)] == [True, True, True, False]
    assert lanes["four_0"].merge_s == pytest.approx(300.0) and lanes["four_2"].merge_s == pytest.approx(500.0)
    assert lanes["two_0"].kind == "ends" and lanes["two_0"].merge_dir == 1
    assert road.merge_points == pytest.approx((300.0, 500.0))
    by = _safe(_rows(tmp_path, net, "[[four,two,one]]", "env.max_agents=32"))
    for name in ("lc2013", "always_merge", "zipper"):
        assert by[name]["merge_success_rate"] > 0.95, (name, by[name])


def exit_road(feed_exit: bool) -> dict[str, str]:
    """A two-lane road that gains an exit lane on the right (to an off-ramp) for 200 m, then a lane drop."""
    conns = [("m1", "m2", 0, 1), ("m1", "m2", 1, 2), ("m2", "off", 0, 0), ("m2", "m3", 1, 0), ("m2", "m3", 2, 1)]
    conns += [("m3", "m4", 1, 0)]
    if feed_exit:
        conns.insert(0, ("m1", "m2", 0, 0))
    return {
        "nod": _nodes(
            ("entry", 0, 0, ""),
            ("gain", 300, 0, ' radius="0"'),
            ("gore", 500, 0, ' radius="0"'),
            ("off_end", 700, -60, ""),
            ("drop", 800, 0, ' radius="0"'),
            ("exit", 1200, 0, ""),
        ),
        "edg": _edges(
            25.0,
            ("m1", "entry", "gain", 2),
            ("m2", "gain", "gore", 3),
            ("off", "gore", "off_end", 1),
            ("m3", "gore", "drop", 2),
            ("m4", "drop", "exit", 1),
        ),
        "con": _connections(*conns),
    }


THROUGH = ["m1", "m2", "m3", "m4"]


def test_a_lane_that_leaves_the_routes_is_an_exit_not_a_merge(tmp_path):
    net = build_plain(exit_road(feed_exit=True), "exit_lane")
    road = build_road(net, [THROUGH])
    exit_lane = road.lanes["m2_0"]
    assert exit_lane.kind == "exit" and not exit_lane.merging and exit_lane.merge_dir == 0
    assert road.lanes["m2_1"].move_dir == 0  # never away into the exit
    assert road.merge_points == pytest.approx((800.0,), abs=5) and road.route_lane_changes
    _safe(_rows(tmp_path, net, "[[m1,m2,m3,m4]]"))


def test_a_lane_no_route_reaches_is_not_the_roads(tmp_path, capsys):
    net = build_plain(exit_road(feed_exit=False), "unreached")
    cfg = compose([f"road.net_file={net}", "road.routes=[[m1,m2,m3,m4]]"])
    road = cfg.env.road_model
    assert (
        road.unreached == ("m2_0",) and "m2_0" not in road.lanes and road.merge_points == pytest.approx((800.0,), abs=5)
    )
    err = capsys.readouterr().err
    assert err.count("merge_rl: info:") == 1 and "'m2_0'" in err and "no route" in err, err
    cfg.env.road_model  # noqa: B018 - built once: no second line
    assert "merge_rl: info:" not in capsys.readouterr().err
    _safe(_rows(tmp_path, net, "[[m1,m2,m3,m4]]", policies="[lc2013,always_merge]"))


def test_a_route_can_leave_at_an_off_ramp_with_its_share(tmp_path, make_env):
    net = build_plain(exit_road(feed_exit=True), "off_ramp")
    routes = [THROUGH, ["m1", "m2", "off"]]
    road = build_road(net, routes, [0.7, 0.3])
    assert road.lanes["m2_0"].kind == "continues" and road.route_shares == pytest.approx((0.7, 0.3))
    assert road.merge_points == pytest.approx((800.0,), abs=5) and road.length_m == pytest.approx(1200.0, abs=5)
    assert [e[0] for e in road.entry_lanes] == [0, 0, 1, 1]
    over = [f"road.net_file={net}", "road.routes=[[m1,m2,m3,m4],[m1,m2,off]]", "road.route_shares=[0.7,0.3]"]
    by = _safe(_rows(tmp_path, net, "[[m1,m2,m3,m4],[m1,m2,off]]", "road.route_shares=[0.7,0.3]"))
    assert all(r["teleports"] == 0 for r in by.values()), by
    # the AVs routed to the off-ramp reach it (their route's lane change is SUMO's)
    env = make_env([*over, "env.av_share=1.0", "env.demand=high", "env.episode_s=90"])
    env.set_seed(0)
    td = env.reset()
    off_avs = set()
    for _ in range(55):
        td["agents", "action"] = td["agents", "action_mask"][..., 1].long()
        td = env.step(td)["next"]
        off_avs |= {v for v in env.session.api.edge.getLastStepVehicleIDs("off") if v.startswith("av.")}
    assert len(off_avs) > 5


def test_the_bottleneck_preset_is_flows_four_two_one_through_zipper_junctions(tmp_path):
    road = compose(["road=bottleneck"]).env.road_model
    lanes = {lid: lane for lid, lane in road.lanes.items() if lane.kind != "internal"}
    assert sorted(lanes) == ["four_0", "four_1", "four_2", "four_3", "one_0", "two_0", "two_1"]
    assert [lanes[f"four_{i}"].kind for i in range(4)] == ["joins", "continues", "joins", "continues"]
    assert [lanes[f"four_{i}"].merging for i in range(4)] == [True, True, True, False]
    assert lanes["two_0"].kind == "joins" and len(road.merge_points) == 2
    assert (lanes["four_0"].merge_s, lanes["four_1"].merge_s) == pytest.approx(road.merge_points)
    net = sumolib_net(road.net_file)
    assert [net.getLane(f"four_{i}").getSpeed() for i in range(4)] == pytest.approx([23.0] * 4)
    rows = _rows(tmp_path, road.net_file, "[[four,two,one]]", "env.right_lane_share=0.75")
    _safe(rows)


def sumolib_net(path):
    import sumolib

    return sumolib.net.readNet(str(path))


MOTORWAY = Path(__file__).parents[2] / "docs" / "examples" / "motorway" / "motorway.net.xml"
_M = "24500112,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge"
_RAMP = "119257908,119257909,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge,24500114"
MOTORWAY_ROUTES = f"[[{_M},24500114],[{_M},4711000],[119257906,{_RAMP}],[119257907,{_RAMP}]]"


def test_the_example_motorway_two_stage_ramp_and_exit_runs_every_rule(tmp_path):
    """Five lanes over 2 km (docs/examples/motorway): a two-lane ramp fed by two ramps narrows to one
    lane, its acceleration lane ends, an exit lane leads to an off-ramp that a route leaves by."""
    over = [f"road.net_file={MOTORWAY}", f"road.routes={MOTORWAY_ROUTES}", "road.route_shares=[0.7,0.1,0.1,0.1]"]
    road = compose(over).env.road_model
    assert road.lanes["119257908_0"].kind == "ends" and road.lanes["119257908_0"].merge_dir == 1
    assert road.lanes["24500113-AddedOnRampEdge_0"].kind == "ends" and len(road.merge_points) == 2
    assert road.lanes["24500114-AddedOffRampEdge_0"].kind == "continues" and road.route_lane_changes
    by = _safe(
        _rows(
            tmp_path,
            MOTORWAY,
            MOTORWAY_ROUTES,
            "road.route_shares=[0.7,0.1,0.1,0.1]",
            "env.max_agents=32",
            episode_s=150,
        )
    )
    for name in ("lc2013", "always_merge", "zipper", "gap_acceptance"):
        assert by[name]["merge_success_rate"] == 1.0 and by[name]["teleports"] == 0, (name, by[name])
    assert by["keep_lane"]["merge_success_rate"] < 1.0  # the ramp's AVs are the policy's to merge
    coop = _rows(
        tmp_path,
        MOTORWAY,
        MOTORWAY_ROUTES,
        "road.route_shares=[0.7,0.1,0.1,0.1]",
        "scenario=cooperative",
        "env.max_agents=48",
        policies="[courtesy]",
        episode_s=150,
    )
    assert _safe(coop)["courtesy"]["merge_success_rate"] == 1.0


def test_an_openstreetmap_motorway_whose_two_lane_ramp_narrows_runs_every_rule(tmp_path):
    """tests/data/osm_two_stage_ramp.osm imported with netconvert's ramp guessing: five lanes, two
    ramps feeding a two-lane ramp whose right lane ends, a 94 m acceleration lane
    (``119257908#0-AddedOnRampEdge``), an exit lane to an off-ramp that one route takes."""
    import subprocess

    from merge_rl.scenario.network import sumo_binary

    osm = Path(__file__).parents[1] / "data" / "osm_two_stage_ramp.osm"
    net = tmp_path / "osm.net.xml"
    cmd = [sumo_binary("netconvert"), "--osm-files", str(osm), "--ramps.guess", "true", "-o", str(net)]
    subprocess.run([*cmd, "--no-warnings", "true"], check=True, capture_output=True)
    main = "119257900,'119257908#0-AddedOnRampEdge','119257908#0','119257908#0-AddedOffRampEdge'"
    ramp = "203,204,'119257908#0-AddedOnRampEdge','119257908#0','119257908#0-AddedOffRampEdge','119257908#1'"
    routes = f"[[{main},'119257908#1'],[{main},301],[201,{ramp}],[202,{ramp}]]"
    road = compose([f"road.net_file={net}", f"road.routes={routes}"]).env.road_model
    ramp_lane, accel = road.lanes["203_0"], road.lanes["119257908#0-AddedOnRampEdge_0"]
    assert ramp_lane.kind == "ends" and ramp_lane.merge_dir == 1 and road.merge_sections["203_0"] > 200
    assert accel.kind == "ends" and accel.merge_dir == 1 and accel.merge_s > ramp_lane.merge_s
    assert road.lanes["119257908#0-AddedOffRampEdge_0"].kind == "continues"  # the off-ramp route's lane
    rows = _rows(tmp_path, net, routes, "road.route_shares=[0.7,0.1,0.1,0.1]", "env.max_agents=32", episode_s=150)
    by = _safe(rows)
    for name in ("lc2013", "always_merge", "zipper", "gap_acceptance"):
        assert by[name]["merge_success_rate"] == 1.0 and by[name]["teleports"] == 0, (name, by[name])


def test_demand_per_route_sets_each_routes_flow(tmp_path):
    import xml.etree.ElementTree as ET

    from merge_rl.envs.merge_env import demand_spec
    from merge_rl.scenario import write_routes

    net = build_plain(exit_road(feed_exit=True), "per_route")
    over = [f"road.net_file={net}", "road.routes=[[m1,m2,m3,m4],[m1,m2,off]]"]
    env = compose([*over, "road.route_flows_vph=[1500,500]", "env.episode_s=3600", "env.demand=low"]).env
    assert env.flow_vph == 2000.0 and env.road_model.route_shares == pytest.approx((0.75, 0.25))
    path = write_routes(demand_spec(env), 1000, tmp_path / "r.rou.xml", env.road_model)
    by_route = [v.get("route") for v in ET.parse(path).getroot().iter("vehicle")]
    assert by_route.count("route0") == pytest.approx(1500, rel=0.1) and by_route.count("route1") == pytest.approx(
        500, rel=0.2
    )
    for extra, words in (
        (["road.route_flows_vph=[1500]"], "must give one flow per route (2)"),
        (["road.route_flows_vph=[1500,500]", "road.route_shares=[0.5,0.5]"], "replaces road.route_shares"),
        (["road.route_flows_vph=[0,0]"], "must be >= 0 with a positive sum"),
    ):
        with pytest.raises(ConfigError, match="road.route_flows_vph") as info:
            compose([*over, *extra])
        assert words in str(info.value) and "\n" not in str(info.value)


def test_on_a_two_stage_ramp_masks_and_distances_follow_each_stage_in_sumo(make_env):
    from merge_rl.envs.merge_env import metrics_dict

    net = build_plain(two_stage_ramp(), "two_stage_env")
    env = make_env(
        [
            f"road.net_file={net}",
            f"road.routes={RAMP_ROUTES}",
            "road.route_shares=[0.3,0.7]",
            "env.av_share=1.0",
            "env.demand=medium",
            "env.episode_s=120",
        ]
    )
    road = env.road
    env.set_seed(1)
    td = env.reset()
    stage1 = stage2 = checked = collisions = 0
    lane_of: dict[str, str] = {}
    for _ in range(75):
        api = env.session.api
        for slot, vid in env.slots.occupied():
            lid = api.vehicle.getLaneID(vid)
            lane = road.lanes[lid]
            assert bool(td["agents", "action_mask"][slot, 1]) == (lane.merging and lane.merge_dir != 0), (vid, lid)
            want = (lane.merge_s - road.s(lid, api.vehicle.getLanePosition(vid))) / road.approach_length_m
            assert float(td["agents", "ego"][slot, 1]) == pytest.approx(min(max(want, 0.0), 1.0), abs=1e-5)
            checked += 1
            lane_of[vid] = lid
        td["agents", "action"] = td["agents", "action_mask"][..., 1].long()  # merge wherever it is legal
        td = env.step(td)["next"]
        collisions += float(metrics_dict(td["metrics"])["collisions"])
        for vid, before in lane_of.items():
            if vid in api.vehicle.getIDList():
                now = api.vehicle.getLaneID(vid)
                stage1 += before == "ramp2_0" and now == "ramp2_1"
                stage2 += before == "accel_0" and now in ("accel_1", "downstream_0")
        lane_of.clear()
    assert checked > 200 and stage1 > 3 and stage2 > 3 and collisions == 0, (checked, stage1, stage2, collisions)
