"""The road generator: the same seed gives the same road, every drawn road is read as any file's is,
and the draws cover what motorways have (layouts, lanes, joins through a minor link, exits, curves)."""

from __future__ import annotations

import collections
import xml.etree.ElementTree as ET

import pytest

from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.scenario.generate import generate_road, road_xml
from merge_rl.scenario.road import build_road

N = 40


@pytest.fixture(scope="module")
def roads():
    return [generate_road(s) for s in range(N)]


def test_the_same_seed_gives_the_same_road():
    a, b = generate_road(7), generate_road(7)
    assert a == b and open(a.net_file).read() == open(b.net_file).read()
    assert generate_road(8).features != a.features


def test_every_drawn_road_is_read_as_a_network_file_is(roads):
    for g in roads:
        road = build_road(g.net_file, g.routes)
        kinds = {lane.kind for lane in road.lanes.values()}
        assert kinds & {"ends", "joins"}, g.features
        assert road.merge_points and road.length_m > 500
        f = g.features
        assert 20.0 <= f["speed_mps"] <= 33.0 and 50.0 <= f["merge_section_m"] <= 400.0
        assert 1 <= f["through_lanes"] <= 5


def test_draws_cover_layouts_joins_exits_and_curves(roads):
    f = [g.features for g in roads]
    layouts = collections.Counter(x["layout"] for x in f)
    assert set(layouts) == {"lane_drop", "on_ramp", "junction"}
    assert {x["accel_end"] for x in f if x["layout"] == "on_ramp"} == {"ends", "joins"}
    assert any(x["exit"] for x in f) and any(x["curve_radius_m"] for x in f)
    assert {x["through_lanes"] for x in f} >= {1, 2, 3, 4, 5}
    assert any(x.get("ramp_lanes") == 2 for x in f) and any(x.get("dropped_lanes") == 2 for x in f)


def test_an_acceleration_lane_that_joins_is_a_minor_link_beside_the_major_one(roads):
    g = next(g for g in roads if g.features.get("accel_end") == "joins")
    conns = [
        c.attrib
        for c in ET.parse(g.net_file).getroot().iter("connection")
        if c.get("from") == "accel" and c.get("to") == "downstream" and c.get("toLane") == "0"
    ]
    assert sorted((c["fromLane"], c["state"]) for c in conns) == [("0", "m"), ("1", "M")]
    road = build_road(g.net_file, g.routes)
    accel = road.lanes["accel_0"]
    assert accel.kind == "joins" and accel.stop_s < accel.merge_s  # queue at the stop line, merge past it


def test_a_junction_merge_has_no_acceleration_lane(roads):
    g = next(g for g in roads if g.features["layout"] == "junction")
    road = build_road(g.net_file, g.routes)
    ramp = road.lanes["ramp_0"]
    assert ramp.kind == "joins" and ramp.merge_dir == 0  # no lane beside it: it can only yield and go
    assert "accel" not in {lane.edge for lane in road.lanes.values()}


def test_a_generated_road_from_the_command_line():
    road = compose(["road.preset=generated", "road.seed=3"]).env.road_model
    assert road.net_file == generate_road(3).net_file
    with pytest.raises(ConfigError, match="road.seed must be an integer >= 0"):
        compose(["road.preset=generated"]).env.road_model


def test_road_xml_of_given_features_builds():
    f = dict(generate_road(0).features, layout="lane_drop", dropped_lanes=2, drop_side="left", through_lanes=2)
    xml, routes = road_xml(f)
    assert routes[0][:2] == ["approach", "middle"] and "<connection" in xml["con"]


def test_an_on_ramp_meets_the_road_beside_it_not_across_it(roads):
    """The ramp's link into the acceleration lane conflicts with no motorway link (a ramp drawn to the
    road's line would cross every lane inside the junction)."""
    from merge_rl.scenario.road import read_network

    ramps = [g for g in roads if g.features["layout"] == "on_ramp"]
    assert ramps
    for g in ramps:
        net = read_network(g.net_file)
        (link,) = net.getEdge("ramp").getLane(0).getOutgoing()
        assert "1" not in link.getJunction()._foes.get(link.getJunctionIndex(), ""), g.features
