"""env.actions=cooperative on the real SUMO: masks, execution of each intent, the observation, the rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from merge_rl.actions import ACTION_SETS
from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.envs import metrics_dict, reward
from merge_rl.envs.observation import EGO_DIM, ObservationParams, leader_follower_view, merge_area_speed
from merge_rl.evaluation.evaluate import make_policy

COOP = ["scenario=cooperative", "env.episode_s=120"]


def _constant(action: int):
    def policy(td):
        td["agents", "action"] = torch.full(td["agents", "mask"].shape, action, dtype=torch.long)
        return td

    return policy


def test_masks_every_av_chooses_ease_off_and_only_the_ending_lane_may_merge(make_env):
    env = make_env(COOP)
    assert env.action_spec["agents", "action"].space.n == ACTION_SETS["cooperative"].n_actions == 4
    env.set_seed(2)
    r = env.rollout(60, _constant(0), break_when_any_done=False)
    mask, legal, ego = r["agents", "mask"], r["agents", "action_mask"], r["agents", "ego"]
    active = mask.any()
    assert active
    assert legal[..., 0].all() and (legal[..., 2] == mask).all()  # keep, ease off: every active AV
    merge_ok = legal[..., 1]
    assert (merge_ok == legal[..., 3]).all()
    assert not (merge_ok & (ego[..., 2] > 0.5)).any()  # never from the continuing lane
    assert (merge_ok | ~mask | (ego[..., 2] > 0.5)).all()  # always from the ending lane (no holds)


def test_a_merge_request_from_the_continuing_lane_is_impossible(make_env):
    env = make_env([*COOP, "env.av_share=1.0"])
    env.set_seed(4)
    r = env.rollout(80, _constant(1), break_when_any_done=False)  # everyone asks to merge, every step
    ego, nxt = r["agents", "ego"], r["next", "agents", "ego"]
    both = r["agents", "mask"] & r["next", "agents", "mask"]
    # an AV already in the continuing lane never leaves it: there is no lane further left to go to
    assert not (both & (ego[..., 2] > 0.5) & (nxt[..., 2] < 0.5)).any()
    assert (both & (ego[..., 2] < 0.5) & (nxt[..., 2] > 0.5)).any()  # ending-lane AVs do merge


def test_ease_off_really_slows_the_av_and_cruise_hands_it_back(make_env):
    env = make_env([*COOP, "env.av_share=1.0", "env.demand=low"])
    env.set_seed(6)
    td = env.reset()
    for _ in range(12):  # let AVs enter and reach speed; every one merges (no queue at the lane end)
        td = env.step(_constant(1)(td))["next"]
    vmax, dt = env.config.speed_limit_mps, env.config.action_interval_s
    expected = env.config.ease_off_decel_mps2 * dt
    v0 = td["agents", "ego"][..., 0] * vmax
    eased = env.step(_constant(3)(td))["next"]  # merge and ease off
    same = td["agents", "mask"] & eased["agents", "mask"] & ~eased["agents", "done"].squeeze(-1)  # same vehicle
    moving = same & (v0 > expected)
    assert moving.sum() >= 3
    slowed = (v0 - eased["agents", "ego"][..., 0] * vmax)[moving]
    assert slowed.min() >= expected - 0.05  # SUMO may slow more (a leader), not less
    assert env.episode.easing
    back = env.step(_constant(1)(eased))["next"]  # cruise again
    assert not env.episode.easing
    same = same & back["agents", "mask"] & ~back["agents", "done"].squeeze(-1)
    free = same & (eased["agents", "ego"][..., 0] * vmax < vmax - 1.0)
    assert free.any()
    gained = (back["agents", "ego"][..., 0] - eased["agents", "ego"][..., 0])[free] * vmax
    assert gained.mean() > 0.5  # car following accelerates them again


def test_leader_follower_view_on_a_hand_built_road():
    # ego at x=100 on the continuing lane (1); own leader at 130, own follower at 80; adjacent leader at 104
    # (ending lane 0), no adjacent follower within range; a far vehicle at 300 is out of range
    x = np.array([100.0, 130.0, 80.0, 104.0, 300.0])
    speed = np.array([20.0, 22.0, 18.0, 10.0, 25.0])
    lane = np.array([1, 1, 1, 0, 1])
    is_av = np.array([True, False, True, False, False])
    p = ObservationParams(neighbour_range_m=50.0, max_neighbours=4, speed_limit_mps=25.0, approach_length_m=300.0)
    view = leader_follower_view(x, speed, lane, is_av, [0], p)
    nb, m = view.neighbours[0], view.neighbour_mask[0]
    assert m.tolist() == [True, True, True, False]
    assert nb[0].tolist() == pytest.approx([(30 - 5) / 50, 2 / 25, 0, 0])
    assert nb[1].tolist() == pytest.approx([(-20 + 5) / 50, -2 / 25, 0, 1])
    assert nb[2].tolist() == pytest.approx([(4 - 5) / 50, -10 / 25, -1, 0])
    assert (nb[3] == 0).all()


def test_team_reward_terms_on_a_hand_built_step():
    cfg = compose(["scenario=cooperative"]).env.reward
    terms = reward.team_terms(delay_s=30.0, interval_s=1.5, discharged=2, emergency_brakes=1)
    assert terms == {"delay": 20.0, "discharge": 2.0, "emergency_brake": 1.0}  # 20 vehicles being delayed
    w = reward.weighted_terms(terms, cfg)
    assert w["delay"] == pytest.approx(-0.1 * 20) and w["emergency_brake"] == pytest.approx(-1.0)
    assert reward.weights(cfg)["speed"] == 0 and reward.weights(cfg)["merge"] == 0


def test_every_agent_gets_the_team_delay_reward(make_env):
    env = make_env(COOP)
    env.set_seed(1)
    r = env.rollout(80, _constant(0), break_when_any_done=False)
    m = metrics_dict(r["next", "metrics"])
    rew, mask = r["next", "agents", "reward"].squeeze(-1), r["agents", "mask"]
    w = env.config.reward
    team = -w.w_delay * m["delay"] / env.config.action_interval_s - w.emergency_brake_penalty * m["emergency_brakes"]
    for t in range(r.shape[0]):
        if mask[t].any():
            assert torch.allclose(rew[t][mask[t]], team[t].expand(int(mask[t].sum())), atol=1e-4)


def test_cooperative_needs_room_for_the_four_neighbours():
    with pytest.raises(ConfigError, match="env.max_neighbours must be >= 4 with env.observation=leader_follower"):
        compose(["scenario=cooperative", "env.max_neighbours=3"])


def test_rules_zipper_and_courtesy_act_as_documented():
    env_cfg = compose(["scenario=cooperative"]).env
    L, R = env_cfg.road_model.approach_length_m, env_cfg.neighbour_range_m
    ego = torch.tensor([[0.5, 200 / L, 0.0], [0.5, 50 / L, 0.0], [0.5, 100 / L, 1.0], [0.5, 100 / L, 1.0]])
    nb = torch.zeros(4, 4, 4)
    nmask = torch.zeros(4, 4, dtype=torch.bool)
    nb[2, 2] = torch.tensor([5 / R, -0.2, -1.0, 0.0])  # a right-lane vehicle 5 m ahead, alongside
    nmask[2, 2] = True
    legal = torch.tensor(
        [[True, True, True, True], [True, True, True, True], [True, False, True, False], [True, False, True, False]]
    )  # merged AVs: no lane to move over to (lane drop)
    td = {
        "agents": {
            "ego": ego,
            "neighbours": nb,
            "neighbour_mask": nmask,
            "mask": torch.ones(4, dtype=torch.bool),
            "action_mask": legal,
        }
    }
    from tensordict import TensorDict

    td = TensorDict(td, batch_size=[])
    zipper = make_policy("zipper", 0, env=env_cfg)(td.clone())["agents", "action"]
    assert zipper.tolist() == [0, 1, 0, 0]  # only within 100 m of the merge point, only AVs that must merge
    courtesy = make_policy("courtesy", 0, env=env_cfg)(td.clone())["agents", "action"]
    assert courtesy.tolist() == [1, 1, 2, 0]  # merge at once; ease off for the vehicle alongside
    td["agents", "action_mask"][2, 1] = td["agents", "action_mask"][2, 3] = True  # a lane to move over to
    courtesy = make_policy("courtesy", 0, env=env_cfg)(td.clone())["agents", "action"]
    assert courtesy.tolist() == [1, 1, 3, 0]  # move over and ease off


def test_merge_area_speed_on_a_hand_built_road():
    # approach 300 m, window 100 m: the area is x in [200, 350] (50 m downstream count too)
    x = np.array([150.0, 210.0, 290.0, 340.0, 400.0])
    speed = np.array([25.0, 10.0, 5.0, 15.0, 25.0])
    assert merge_area_speed(x, speed, 300.0, 100.0, 25.0) == pytest.approx((10 + 5 + 15) / 3 / 25)
    assert merge_area_speed(x[[0, 4]], speed[[0, 4]], 300.0, 100.0, 25.0) == 1.0  # nobody there: free road
    assert merge_area_speed([], [], 300.0, 100.0, 25.0) == 1.0


def test_merge_broadcast_appends_the_merge_area_speed_to_every_ego(make_env):
    import libsumo

    env = make_env([*COOP, "env.merge_broadcast_m=150", "env.demand=high"])
    assert env.observation_spec["agents", "ego"].shape[-1] == EGO_DIM + 1
    env.set_seed(3)
    td = env.reset()
    seen = []
    for _ in range(40):
        td = env.step(_constant(1)(td))["next"]
        mask = td["agents", "mask"]
        if not mask.any():
            continue
        xs, vs = [], []
        for v in libsumo.vehicle.getIDList():  # SUMO's own state, read independently of the env
            if libsumo.vehicle.getRoadID(v):
                xs.append(libsumo.vehicle.getPosition(v)[0])
                vs.append(libsumo.vehicle.getSpeed(v))
        want = merge_area_speed(xs, vs, env.road.merge_points, 150.0, env.config.speed_limit_mps)
        got = td["agents", "ego"][..., EGO_DIM]
        assert torch.allclose(got[mask], torch.full((int(mask.sum()),), want), atol=1e-5)  # the same for all
        assert (got[~mask] == 0).all()
        seen.append(want)
    assert min(seen) < 0.9  # the merge area slows down at high demand: the feature moves
    plain = make_env(COOP)
    assert plain.observation_spec["agents", "ego"].shape[-1] == EGO_DIM  # off by default


def test_merge_broadcast_must_lie_within_the_approach():
    with pytest.raises(ConfigError, match="env.merge_broadcast_m must be 0"):
        compose(["scenario=cooperative", "env.merge_broadcast_m=400"])


def test_under_lc2013_the_ease_off_intent_acts_and_the_lane_intent_does_not(make_env):
    """env.control=lc2013: SUMO changes lanes; an oracle may still meter on top (the lc2013 rule never eases)."""
    speeds = {}
    for action in (0, 1, 2):
        env = make_env([*COOP, "env.control=lc2013", "env.av_share=1.0", "env.demand=low"])
        env.set_seed(6)
        r = env.rollout(40, _constant(action), break_when_any_done=False)
        mask = r["next", "agents", "mask"]
        speeds[action] = (r["next", "agents", "ego"][..., 0][mask].mean().item(), r["next", "agents", "ego"].clone())
        assert action != 2 or env.episode.easing
        env.close()
    assert torch.equal(speeds[0][1], speeds[1][1])  # a lane-change request changes nothing: LC2013 decides
    assert speeds[2][0] < speeds[0][0] - 0.1  # easing off slows the AVs down
