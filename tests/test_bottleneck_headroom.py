"""The headroom screen on the 4 -> 2 -> 1 bottleneck: its demand (even split, steady inflow, levels at
the maximum flow before breakdown) and the oracle's per-junction merge areas, on a short SUMO run."""

import importlib.util
from pathlib import Path

import libsumo
import torch

from merge_rl.envs import MergeEnv
from merge_rl.evaluation.evaluate import compose_eval

ROOT = Path(__file__).resolve().parents[1]


def script(folder: str, name: str):
    spec = importlib.util.spec_from_file_location(f"{folder}_{name}", ROOT / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bottleneck_ramp_feeds_its_four_lanes_evenly():
    capacity = script("experiments", "bottleneck_capacity")
    from merge_rl.config import EnvConfig, RoadConfig

    road = EnvConfig(road=RoadConfig(preset="bottleneck")).road_model
    share = capacity.merging_share("bottleneck")
    assert share == 0.75 and capacity.merging_share("lane_drop") == 0.5
    assert capacity.merging_share("bottleneck", "continuing_lane_only") == 0.0
    departures = capacity.ramp_departures(road, 0, [2000.0] * 10, share)  # 10 min at 2,000 veh/h
    per_lane = [sum(1 for _, e, _ in departures if e == k) for k in range(len(road.entry_lanes))]
    assert len(per_lane) == 4 and max(per_lane) - min(per_lane) <= 1, per_lane  # evenly spaced, 500 veh/h each
    assert abs(sum(per_lane) - 2000 / 6) <= 4


def test_bottleneck_cell_is_steady_even_and_at_the_max_flow():
    headroom = script("benchmarks", "headroom")
    base = headroom.cell_overrides("bottleneck", "eidm", 0.3, 2000.0, [1.0, 1.1], steady=True)
    assert "env.right_lane_share=0.75" in base and "+env.demand_levels_vph.x110=2200" in base
    env = compose_eval(base).env
    assert env.flow_episode_jitter == env.flow_segment_jitter == 0 and env.right_lane_share == 0.75
    fluctuating = compose_eval(headroom.cell_overrides("lane_drop", "eidm", 0.3, 2000.0, [1.0])).env
    assert fluctuating.flow_segment_jitter > 0 and fluctuating.right_lane_share == 0.5  # other roads as before
    grid = headroom.oracle_grid(base, "coarse")
    assert grid["areas"] == ["last", "each"] and grid["move_over_m"] == [0]  # two junctions, no lane to move to
    assert grid["lanes"] == ["both"] and len(headroom.settings(grid)) == 24
    assert headroom.oracle_grid(headroom.cell_overrides("lane_drop", "krauss", 0.3, 2500.0, [1.0]), "coarse")[
        "areas"
    ] == ["first"]
    assert headroom.LEVEL_OF["max_flow"] == "max_pre_breakdown_vph"


def test_oracle_eases_off_the_avs_upstream_of_each_slow_junction():
    oracle_metering = script("experiments", "oracle_metering")
    headroom = script("benchmarks", "headroom")
    base = headroom.cell_overrides("bottleneck", "krauss", 0.5, 2400.0, [1.0], steady=True)
    cfg = compose_eval([*base, "policies=[zipper]", "seeds=[1000]", "demand=[x100]", "env.episode_s=60"]).env
    road = cfg.road_model
    kwargs = dict(zipper_m=150, from_m=100, lanes="both", window_m=150, road=road, speed_limit_mps=cfg.speed_limit_mps)
    last = oracle_metering.OracleMeter(trigger_mps=100, areas="last", **kwargs)
    assert [a[0] for a in last.merge_areas] == [road.merge_points[-1]]
    always = oracle_metering.OracleMeter(trigger_mps=100, areas="each", **kwargs)  # every junction "slow"
    never = oracle_metering.OracleMeter(trigger_mps=0, areas="each", **kwargs)
    assert [a[0] for a in always.merge_areas] == list(road.merge_points) and len(road.merge_points) == 2
    env = MergeEnv(cfg)
    try:
        for oracle in (always, never, last):
            oracle.bind(env)
        env.set_seed(1000)
        with torch.no_grad():
            td = env.rollout(30, oracle_metering.oracle_module(never), break_when_any_done=True)[-1]["next"]
        n = td["agents", "ego"].shape[0]
        s = always.slot_positions(n)
        occupied = env.slots.occupied()
        assert occupied, "no AV in the zone after 45 s"
        for slot, vid in occupied:  # the env's route coordinate of each slot's AV, as SUMO has it now
            assert abs(s[slot] - road.s(libsumo.vehicle.getLaneID(vid), libsumo.vehicle.getLanePosition(vid))) < 1e-6
        free = [k for k in range(n) if k not in {slot for slot, _ in occupied}]
        assert torch.isnan(s[free]).all()
        # easing off upstream of the first (570 m) or the last (850 m) junction by 100 m: s <= 750 m
        expected = torch.zeros(n, dtype=torch.bool)
        for slot, _ in occupied:
            expected[slot] = bool(s[slot] <= road.merge_points[-1] - 100)
        assert torch.equal(always.upstream_of_slow(n), expected) and expected.any()
        assert not never.upstream_of_slow(n).any()
        keys = ("ego", "neighbours", "neighbour_mask", "action_mask")
        action = always(*(td["agents", k] for k in keys))
        assert torch.equal(action // 2 == 1, expected & (td["agents", "ego"][:, 0] > 0))  # ease off where moving
    finally:
        env.close()
