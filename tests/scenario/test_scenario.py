"""The road and the demand: built from parameters, reproducible from a seed."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import sumolib

from merge_rl.config import EnvConfig
from merge_rl.scenario import DemandSpec, preset_network, sample_departures, write_routes


def test_network_has_exact_lengths_and_a_dead_end_right_lane(tmp_path, monkeypatch):
    monkeypatch.setenv("MERGE_RL_CACHE", str(tmp_path))
    path = preset_network("lane_drop", approach_length_m=300.0, downstream_length_m=500.0, speed_limit_mps=25.0)
    assert preset_network("lane_drop", 300.0, 500.0, 25.0) == path  # cached by parameters
    assert preset_network("lane_drop", 250.0, 500.0, 25.0) != path
    net = sumolib.net.readNet(str(path))
    approach, down = net.getEdge("approach"), net.getEdge("downstream")
    assert approach.getLaneNumber() == 2 and down.getLaneNumber() == 1
    assert abs(approach.getLane(0).getLength() - 300.0) < 1e-6
    assert abs(down.getLane(0).getLength() - 500.0) < 1e-6
    assert not approach.getLane(0).getOutgoing()  # the right lane ends: a vehicle on it must change left
    assert [c.getToLane().getID() for c in approach.getLane(1).getOutgoing()] == ["downstream_0"]


SPEC = DemandSpec(flow_vph=1800.0, merging_lane_share=0.5, av_share=0.3, horizon_s=3600.0)


def test_same_seed_same_demand_and_other_seeds_differ():
    assert sample_departures(SPEC, 4) == sample_departures(SPEC, 4)
    assert sample_departures(SPEC, 4) != sample_departures(SPEC, 5)


def test_flows_fluctuate_around_the_level_and_shares_hold():
    counts, avs, right = [], 0, 0
    for seed in range(20):
        d = sample_departures(SPEC, seed)
        counts.append(len(d))
        avs += sum(a for _, _, a in d)
        right += sum(lane == 0 for _, lane, _ in d)
    total = sum(counts)
    assert abs(np.mean(counts) - 1800) < 0.05 * 1800  # one hour at 1800 veh/h on average
    assert np.std(counts) > 30  # per-episode factor U(0.8, 1.2): episodes differ in volume
    assert abs(avs / total - 0.3) < 0.02 and abs(right / total - 0.5) < 0.03


def test_route_file_is_valid_sumo_input(tmp_path):
    path = write_routes(DemandSpec(1000.0, 0.5, 0.5, 120.0), 3, tmp_path / "r.rou.xml", EnvConfig().road_model)
    root = ET.parse(path).getroot()
    vehicles = root.findall("vehicle")
    assert {v.get("type") for v in vehicles} == {"av", "hdv"}
    assert all(v.get("id").startswith(v.get("type") + ".") for v in vehicles)
    departs = [float(v.get("depart")) for v in vehicles]
    assert departs == sorted(departs) and departs[-1] <= 120.0
    assert {v.get("departLane") for v in vehicles} == {"0", "1"}
