"""User-supplied SUMO files (road.net_file, env.route_file): broken ones are refused in one line
naming the field, the path and what to fix, before any SUMO starts; good ones run on real SUMO."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest
import torch

from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.scenario import preset_network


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
    net = ET.parse(preset_network("lane_drop"))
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

    def straight(root):  # both approach lanes continue: nothing merges
        edge = next(e for e in root.findall("edge") if e.get("id") == "downstream")
        lane = edge.find("lane")
        twin = ET.SubElement(edge, "lane", dict(lane.attrib, id="downstream_1", index="1"))
        twin.set("shape", "300.00,1.60 800.00,1.60")
        ET.SubElement(
            root,
            "connection",
            {"from": "approach", "to": "downstream", "fromLane": "0", "toLane": "0", "dir": "s", "state": "M"},
        )
        for c in root.findall("connection"):
            if c.get("from") == "approach" and c.get("fromLane") == "1":
                c.set("toLane", "1")
                c.attrib.pop("via", None)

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
        "straight": variant("straight", straight),
        "no_through_lane": variant("cut", cut_lane1),
        "bad_length": variant("bad_length", bad_length),
        "bad_edge_routes": text("edge.rou.xml", _routes(MIXED, edges="approach exit")),
        "empty_routes": text("empty.rou.xml", _routes("")),
        "hdv_only_routes": text("hdv.rou.xml", _routes('  <vehicle id="hdv.0" type="car" route="main" depart="0"/>\n')),
    }


# (overrides with {placeholders} from `files`, words the one-line ConfigError must contain)
BAD_FILES = [
    (["road.net_file={missing}"], ["road.net_file=", "nope.net.xml", "does not exist"]),
    (["road.net_file={folder}"], ["road.net_file=", "is not a file"]),
    (["road.net_file={garbage}"], ["road.net_file=", "is not valid XML"]),
    (["road.net_file={routes}"], ["road.net_file=", "is not a SUMO network", "<routes>"]),
    (["road.net_file={renamed}"], ["road.routes[0] names edge 'approach'", "not in the network", "ramp"]),
    (["road.net_file={no_through_lane}"], ["road.routes[0] is not connected", "'approach'", "'downstream'"]),
    (["road.net_file={bad_length}"], ["road.net_file=", "is not a readable SUMO network"]),
    (["road.net_file={straight}"], ["road.net_file=", "no lane that ends or joins"]),
    (["road.net_file={net}", "road.routes=[[approach,downstream,approach]]"], ["road.routes[0] is not connected"]),
    (["road.net_file={net}", "road.routes=[[downstream,approach]]"], ["road.routes[0] is not connected"]),
    (["road.net_file={net}", "road.route_shares=[0.5,0.5]"], ["road.route_shares has 2 entries for 1 routes"]),
    (
        ["road.net_file={net}", "env.action_interval_s=12.5", "env.episode_s=30"],
        ["env.action_interval_s must be <= 12 s", "lane 'approach_0' can merge"],
    ),
    (["env.route_file={missing}"], ["env.route_file=", "does not exist"]),
    (["env.route_file={garbage}"], ["env.route_file=", "is not valid XML"]),
    (["env.route_file={net}"], ["env.route_file=", "is not a SUMO route file", "<net>"]),
    (["env.route_file={bad_edge_routes}"], ["env.route_file=", "route 'main' using edge 'exit'", "not in the network"]),
    (["road.net_file={renamed}", "env.route_file={routes}"], ["road.routes[0] names edge 'approach'"]),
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
    cfg = compose(["road.net_file=road.net.xml", "env.route_file=flow.rou.xml"])  # relative to the cwd
    assert cfg.env.road.net_file == str(files["net"]) and cfg.env.route_file == str(files["flow_routes"])
    assert cfg.road is cfg.env.road


def test_env_runs_custom_net_and_routes_on_sumo_and_keeps_the_users_file(files, make_env):
    from merge_rl.envs.merge_env import metrics_dict

    env = make_env([f"road.net_file={files['net']}", f"env.route_file={files['routes']}", "env.episode_s=30"])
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
