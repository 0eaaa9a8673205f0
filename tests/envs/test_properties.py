"""Property-based tests over valid scenario configs: the env builds, its specs hold, and the agent
masks stay consistent with SUMO's own vehicle list over a rollout (libsumo: one env at a time)."""

from __future__ import annotations

import math

import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

import merge_rl
from merge_rl.envs import metrics_dict
from merge_rl.limits import road_neighbours
from merge_rl.policies import make_rule_policy
from merge_rl.scenario import is_av

APPROACH_EDGE = "approach"  # the lane-drop road's controlled edge

# the demand level the env uses (env.demand=medium) gets a flow drawn from the whole valid range
scenarios = st.fixed_dictionaries(
    {
        "env.max_agents": st.integers(1, 8),
        "env.max_neighbours": st.integers(1, 6),
        "env.neighbour_range_m": st.floats(2.0, 60.0),
        "env.demand_levels_vph.medium": st.floats(0.0, 3000.0),
        "env.av_share": st.floats(0.0, 1.0),
        "env.right_lane_share": st.floats(0.0, 1.0),
        "env.episode_s": st.floats(15.0, 45.0),
        "seed": st.integers(0, 2**16),
    }
)


def _overrides(params: dict) -> list[str]:
    params = {k: round(v, 4) if isinstance(v, float) else v for k, v in params.items()}
    # no more neighbour slots than cars fit within the range (the config refuses more: merge_rl/limits.py)
    params["env.max_neighbours"] = min(params["env.max_neighbours"], road_neighbours(params["env.neighbour_range_m"]))
    return [f"{k}={v}" for k, v in params.items()]


EDGES = dict(  # the bounds of the ranges, besides what hypothesis draws
    empty={
        "env.max_agents": 1,
        "env.max_neighbours": 1,
        "env.neighbour_range_m": 2.0,
        "env.demand_levels_vph.medium": 0.0,
        "env.av_share": 0.0,
        "env.right_lane_share": 0.0,
        "env.episode_s": 15.0,
        "seed": 0,
    },
    full={
        "env.max_agents": 8,
        "env.max_neighbours": 6,
        "env.neighbour_range_m": 60.0,
        "env.demand_levels_vph.medium": 3000.0,
        "env.av_share": 1.0,
        "env.right_lane_share": 1.0,
        "env.episode_s": 45.0,
        "seed": 1,
    },
)


@settings(
    max_examples=8,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(params=scenarios)
@example(params=EDGES["empty"])
@example(params=EDGES["full"])
def test_any_valid_scenario_builds_holds_its_specs_and_masks_match_sumo(params):
    env = merge_rl.make_env(_overrides(params) + ["env.demand=medium"])
    try:
        check_env_specs(env, seed=params["seed"])
        env.set_seed(params["seed"])
        td = env.reset()
        policy = make_rule_policy("random", seed=params["seed"])
        api = env.session.api
        N, K = env.n_slots, env.config.max_neighbours
        steps, prev_mask = 0, td["agents", "mask"].clone()
        seen = 0  # most agents acting at once
        while True:
            td = env.step(policy(td))
            nxt = td["next"]
            steps += 1
            mask = nxt["agents", "mask"]
            assert mask.shape == (N,) and nxt["agents", "neighbours"].shape == (N, K, 4)
            in_slots = {env.slots.vehicle_of[i] for i in torch.nonzero(mask).flatten().tolist()}
            in_zone = {v for v in api.vehicle.getIDList() if is_av(v) and api.vehicle.getRoadID(v) == APPROACH_EDGE}
            assert in_slots == in_zone - env.episode.overflow
            assert len(in_slots) == int(mask.sum()) <= N
            assert (nxt["agents", "ego"][~mask] == 0).all()
            assert not nxt["agents", "neighbour_mask"][~mask].any()
            done = nxt["agents", "done"].squeeze(-1)
            assert not (done & mask).any()  # a slot done at t is masked at t+1 (reused only later)
            assert not (done & ~prev_mask).any()  # only an acting slot can finish
            m = metrics_dict(nxt["metrics"])
            assert int(m["agents"]) == int(mask.sum()) and int(m["vehicles"]) <= len(api.vehicle.getIDList())
            assert torch.isfinite(nxt["metrics"]).all() and torch.isfinite(nxt["agents", "reward"]).all()
            if env.config.av_share == 0.0 or env.config.flow_vph == 0.0:
                assert not mask.any()  # no AV is ever inserted
            prev_mask = mask
            seen = max(seen, int(mask.sum()))
            if nxt["done"].item():
                break
            td = nxt.exclude("metrics")
        busy = env.config.flow_vph >= 1500 and env.config.av_share >= 0.5 and env.config.episode_s >= 30
        assert seen > 0 or not busy  # >= 6 AVs expected: some of them act
        if params == EDGES["full"]:
            assert seen == N  # 3000 veh/h, all AVs: every slot fills
        assert nxt["truncated"].item() and not nxt["terminated"].item()
        assert steps == math.ceil((env.config.episode_s - 1e-6) / env.config.action_interval_s)
    finally:
        env.close()
