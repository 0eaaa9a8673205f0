"""A distribution of roads drawn per episode (``env.mix``): the draw, the config checks, the real SUMO."""

from __future__ import annotations

import collections
import dataclasses

import pytest
import torch

from merge_rl import compose
from merge_rl.config import ConfigError, EnvConfig, RoadMixConfig
from merge_rl.envs import MergeEnv
from merge_rl.envs.road_mix import draw

TWO = [{"preset": "lane_drop", "capacity_vph": 2500.0}, {"preset": "on_ramp", "capacity_vph": 4600.0, "weight": 3.0}]


def test_draw_is_a_function_of_the_episode_seed_and_follows_the_weights():
    mix = RoadMixConfig(roads=TWO, demand=["low", "high"], av_share=[0.4, 0.6])
    assert draw(mix, 123) == draw(mix, 123)
    draws = [draw(mix, s) for s in range(2000)]
    roads = collections.Counter(d.road for d in draws)
    assert 0.70 < roads[1] / len(draws) < 0.80  # weight 3 of 4
    assert {d.demand for d in draws} == {"low", "high"}
    assert all(0.4 <= d.av_share <= 0.6 for d in draws)


@pytest.mark.parametrize(
    "mix, field",
    [
        (RoadMixConfig(roads=[{"preset": "lane_drop"}]), "env.mix.roads[0]"),
        (RoadMixConfig(roads=[{"preset": "lane_drop", "capacity_vph": 2500.0, "lanes": 2}]), "env.mix.roads[0]"),
        (RoadMixConfig(roads=[{"preset": "lane_drop", "capacity_vph": -1.0}]), "env.mix.roads[0].capacity_vph"),
        (RoadMixConfig(roads=TWO, demand=["rush"]), "env.mix.demand"),
        (RoadMixConfig(roads=TWO, av_share=[0.8, 0.2]), "env.mix.av_share"),
    ],
)
def test_a_bad_mix_is_one_config_error_naming_the_field(mix, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        EnvConfig(mix=mix).validate()


def test_experiment_general_composes_its_mix():
    cfg = compose(["experiment=general"])
    assert cfg.env.observation == "general" and len(cfg.env.mix.roads) > 20
    presets = {r["preset"] for r in cfg.env.mix.roads}
    assert {"lane_drop", "lane_drop_3", "on_ramp", "generated"} <= presets
    assert all(r.get("seed", 0) < 500 for r in cfg.env.mix.roads)  # the held-out roads are not in it


def test_each_episode_drives_its_drawn_road_in_sumo():
    base = compose(["scenario=cooperative", "env.observation=general", "env.episode_s=15"]).env
    env = MergeEnv(dataclasses.replace(base, mix=RoadMixConfig(roads=TWO, demand=["high"])))
    try:
        env.set_seed(3)
        seen = {}
        for _ in range(8):
            r = env.rollout(100, break_when_any_done=True)
            d = env.draw
            seen[d.road] = env.road.net_file
            assert env.config.demand_levels_vph["high"] == pytest.approx(1.2 * TWO[d.road]["capacity_vph"])
            assert env.config.av_share == d.av_share
            assert r["next", "agents", "ego"].shape[-2:] == (base.max_agents, 9)
            assert env.session.api.simulation.getNetBoundary() is not None
            lanes = set(env.session.api.lane.getIDList())
            assert set(env.road.lane_row) & lanes  # SUMO has the drawn road's network loaded
        assert len(seen) == 2 and seen[0] != seen[1]
    finally:
        env.close()
    assert torch.is_tensor(r["next", "metrics"])
