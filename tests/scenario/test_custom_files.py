"""User-supplied SUMO files (env.net_file, env.route_file): broken ones are refused in one line
naming the field, the path and what to fix, before any SUMO starts; good ones run on real SUMO."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import torch

from merge_rl.config import ConfigError, compose
from merge_rl.scenario import RoadGeometry, build_network


def _routes(vehicles: str, edges: str = "approach downstream") -> str:
    return (
        "<routes>\n"
        '  <vType id="car" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="25"/>\n'
        f'  <route id="main" edges="{edges}"/>\n'
        f"{vehicles}"
        "</routes>\n"
    )


MIXED = "".join(
    f'  <vehicle id="{"av" if n % 2 else "hdv"}.{n}" type="car" route="main" depart="{n:.1f}" '
    f'departLane="{n % 2}" departSpeed="max"/>\n'
    for n in range(12)
)
AV_FLOW = '  <flow id="av.f" type="car" route="main" begin="0" end="20" period="2" departLane="0" departSpeed="max"/>\n'


@pytest.fixture
def files(tmp_path):
    """A copy of the generated road, then variants of it and of a route file, by name."""
    net = ET.parse(build_network(RoadGeometry()))
    good_net = tmp_path / "road.net.xml"
    net.write(good_net)

    def variant(name, edit):
        tree = ET.parse(good_net)
        edit(tree.getroot())
        path = tmp_path / f"{name}.net.xml"
        tree.write(path)
        return path

    def rename_approach(root):
        for e in root.iter():
            for k, v in list(e.attrib.items()):
                if v == "approach" or v.startswith("approach_"):
                    e.set(k, v.replace("approach", "ramp", 1))

    def drop_lane1(root):
        edge = next(e for e in root.findall("edge") if e.get("id") == "approach")
        edge.remove(next(lane for lane in edge.findall("lane") if lane.get("index") == "1"))

    def connect_lane0(root):
        ET.SubElement(root, "connection", {"from": "approach", "to": "downstream", "fromLane": "0", "toLane": "0"})

    def bad_length(root):
        next(e for e in root.findall("edge") if e.get("id") == "downstream").find("lane").set("length", "long")

    def cut_lane1(root):
        for c in [c for c in root.findall("connection") if c.get("from") == "approach"]:
            root.remove(c)

    def text(name, body):
        path = tmp_path / name
        path.write_text(body)
        return path

    (tmp_path / "folder").mkdir()
    return {
        "net": good_net,
        "routes": text("mixed.rou.xml", _routes(MIXED)),
        "flow_routes": text("flow.rou.xml", _routes(AV_FLOW)),
        "missing": tmp_path / "nope.net.xml",
        "folder": tmp_path / "folder",
        "garbage": text("garbage.xml", "this is <not xml"),
        "renamed": variant("renamed", rename_approach),
        "one_lane": variant("one_lane", drop_lane1),
        "lane0_continues": variant("lane0", connect_lane0),
        "no_through_lane": variant("cut", cut_lane1),
        "bad_length": variant("bad_length", bad_length),
        "bad_edge_routes": text("edge.rou.xml", _routes(MIXED, edges="approach exit")),
        "empty_routes": text("empty.rou.xml", _routes("")),
        "hdv_only_routes": text("hdv.rou.xml", _routes('  <vehicle id="hdv.0" type="car" route="main" depart="0"/>\n')),
    }


# (overrides with {placeholders} from `files`, words the one-line ConfigError must contain)
BAD_FILES = [
    (["env.net_file={missing}"], ["env.net_file=", "nope.net.xml", "does not exist"]),
    (["env.net_file={folder}"], ["env.net_file=", "is not a file"]),
    (["env.net_file={garbage}"], ["env.net_file=", "is not valid XML"]),
    (["env.net_file={routes}"], ["env.net_file=", "is not a SUMO network", "<routes>"]),
    (["env.net_file={renamed}"], ["env.net_file=", "has no edge 'approach'", "'ramp'"]),
    (["env.net_file={one_lane}"], ["env.net_file=", "has 1 lane(s) on edge 'approach', expected 2"]),
    (["env.net_file={net}", "env.approach_length_m=250"],
     ["env.net_file=", "'approach' 300 m long but env.approach_length_m=250", "set env.approach_length_m=300"]),
    (["env.net_file={net}", "env.downstream_length_m=400"], ["env.net_file=", "set env.downstream_length_m=500"]),
    (["env.net_file={lane0_continues}"], ["env.net_file=", "continues lane 0 of 'approach'", "must end"]),
    (["env.net_file={no_through_lane}"], ["env.net_file=", "no connection from lane 1"]),
    (["env.net_file={bad_length}"], ["env.net_file=", "lane of edge 'downstream' without a numeric length"]),
    (["env.route_file={missing}"], ["env.route_file=", "does not exist"]),
    (["env.route_file={garbage}"], ["env.route_file=", "is not valid XML"]),
    (["env.route_file={net}"], ["env.route_file=", "is not a SUMO route file", "<net>"]),
    (["env.route_file={bad_edge_routes}"], ["env.route_file=", "route 'main' using edge 'exit'", "not in the network"]),
    (["env.net_file={renamed}", "env.route_file={routes}"], ["env.net_file=", "has no edge 'approach'"]),
    (["env.route_file={empty_routes}"], ["env.route_file=", "has no <vehicle>, <trip> or <flow>"]),
    (["env.route_file={hdv_only_routes}"], ["env.route_file=", "has no AV", "'av.'"]),
    (["env.route_file="], ["env.route_file", "must be a path or null"]),
]


@pytest.mark.parametrize("overrides,expected", BAD_FILES, ids=lambda v: v[0] if isinstance(v, list) else None)
def test_a_broken_sumo_file_is_refused_in_one_line_naming_field_and_fix(files, overrides, expected):
    with pytest.raises(ConfigError) as info:
        compose([o.format(**files) for o in overrides])
    msg = str(info.value)
    assert "\n" not in msg, msg
    for word in expected:
        assert word in msg, msg


def test_good_files_pass_and_are_stored_as_absolute_paths(files, monkeypatch):
    monkeypatch.chdir(files["net"].parent)
    cfg = compose(["env.net_file=road.net.xml", "env.route_file=flow.rou.xml"])  # relative to the cwd
    assert cfg.env.net_file == str(files["net"]) and cfg.env.route_file == str(files["flow_routes"])


def test_env_runs_custom_net_and_routes_on_sumo_and_keeps_the_users_file(files, make_env):
    from merge_rl.envs.merge_env import metrics_dict

    env = make_env([f"env.net_file={files['net']}", f"env.route_file={files['routes']}", "env.episode_s=30"])
    env.set_seed(0)
    file_avs = {f"av.{n}" for n in range(1, 12, 2)}
    for episode in range(2):  # the second episode reads the same file again
        td = env.reset()
        agents, departed = set(), 0
        for _ in range(20):  # 30 s at a decision every 1.5 s
            td["agents", "action"] = torch.ones(env.n_slots, dtype=torch.long)  # always merge
            td = env.step(td)["next"]
            agents |= {vid for _, vid in env.slots.occupied()}
            departed += int(metrics_dict(td["metrics"])["departed"])
        assert bool(td["done"]), "the episode ends at env.episode_s"
        assert departed == 12, f"episode {episode}: {departed} of the file's 12 vehicles departed"
        assert agents and agents <= file_avs, agents  # the policy controls the file's AVs, only them
        assert files["routes"].is_file(), "the user's route file was deleted"
    assert env.session.command[env.session.command.index("--net-file") + 1] == str(files["net"])
