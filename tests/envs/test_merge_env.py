"""Integration tests of MergeEnv against the real SUMO (libsumo in-process, one env at a time)."""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

import merge_rl
from merge_rl.envs import metrics_dict, reward
from merge_rl.envs.observation import local_view
from merge_rl.policies import make_rule_policy
from merge_rl.scenario import is_av

APPROACH_EDGE = "approach"  # the lane-drop road's controlled edge

SHORT = ["env.episode_s=120"]


def random_policy(seed=0):
    return make_rule_policy("random", seed=seed)


def test_check_env_specs_serial(make_env):
    env = make_env(SHORT)
    check_env_specs(env)


def test_check_env_specs_parallel():
    env = ParallelEnv(2, merge_rl.make_env)
    try:
        check_env_specs(env)
        env.set_seed(3)
        r = env.rollout(20, random_policy(), break_when_any_done=False)
        assert r.batch_size == (2, 20)
        # two workers simulate two different episodes
        assert not torch.equal(r["next", "metrics"][0], r["next", "metrics"][1])
    finally:
        env.close()


def _sumo_avs_in_zone(env):
    api = env.session.api
    return {v for v in api.vehicle.getIDList() if is_av(v) and api.vehicle.getRoadID(v) == APPROACH_EDGE}


def test_rollout_masks_agree_with_sumo_and_agents_vary(make_env):
    env = make_env(["env.episode_s=300", "env.demand=high"])
    env.set_seed(11)
    td = env.reset()
    policy = random_policy(1)
    counts = []
    for _ in range(300):
        td = env.step(policy(td))
        nxt = td["next"]
        mask = nxt["agents", "mask"]
        in_slots = {env.slots.vehicle_of[i] for i in torch.nonzero(mask).flatten().tolist()}
        assert in_slots == _sumo_avs_in_zone(env) - env.episode.overflow
        assert (nxt["agents", "ego"][~mask] == 0).all()
        # a slot done at t is masked at t+1 (freed, reusable only later)
        assert not (nxt["agents", "done"].squeeze(-1) & mask).any()
        counts.append(int(mask.sum()))
        if nxt["done"].item():
            break
        td = nxt.exclude("metrics")
    assert len(set(counts)) >= 4, counts
    assert nxt["done"].item() and nxt["truncated"].item() and not nxt["terminated"].item()


def test_observation_and_reward_match_sumo_per_vehicle_queries(make_env):
    """The batched subscription path gives what per-vehicle TraCI getters give, and the reward
    equals the paper's formula on those values."""
    env = make_env(SHORT)
    env.set_seed(2)
    td = env.reset()
    policy = make_rule_policy("keep_lane")
    checked = 0
    for _ in range(80):
        prev_vehicles = {s: v for s, v in env.slots.occupied()}
        td = env.step(policy(td))
        nxt = td["next"]
        api = env.session.api
        ids = [v for v in api.vehicle.getIDList() if api.vehicle.getRoadID(v)]
        x = np.array([api.vehicle.getPosition(v)[0] for v in ids])
        speed = np.array([api.vehicle.getSpeed(v) for v in ids])
        lane = np.array([api.vehicle.getLaneIndex(v) if api.vehicle.getRoadID(v) == APPROACH_EDGE else 1 for v in ids])
        av = np.array([is_av(v) for v in ids])
        for s, v in env.slots.occupied():
            view = local_view(x, speed, lane, av, [ids.index(v)], env.obs_params)
            torch.testing.assert_close(nxt["agents", "ego"][s], torch.from_numpy(view.ego[0]))
            torch.testing.assert_close(nxt["agents", "neighbours"][s], torch.from_numpy(view.neighbours[0]))
            if prev_vehicles.get(s) == v:  # acted at t: its reward is the formula at t+1
                terms = reward.agent_terms(view, np.array([False]), env.config.reward)  # no collision here
                expected = float(reward.total(terms, env.config.reward)[0])
                assert nxt["agents", "reward"][s].item() == pytest.approx(expected, abs=1e-5)
                checked += 1
        td = nxt.exclude("metrics")
    assert checked > 20


def test_slots_are_reused_by_new_vehicles(make_env):
    env = make_env(["env.max_agents=4", "env.episode_s=200"])
    env.set_seed(4)
    r = env.rollout(200, random_policy(), break_when_any_done=True)
    done = r["next", "agents", "done"].squeeze(-1)
    mask = r["agents", "mask"]
    reused = False
    for t, i in torch.nonzero(done).tolist():
        if mask[t + 2 :, i].any():
            reused = True
    assert reused
    assert metrics_dict(r["next", "metrics"])["overflow"].sum() > 0  # 4 slots overflow at medium demand


def test_same_seed_and_actions_give_same_rollout(make_env):
    def run():
        env = make_env(SHORT)
        env.set_seed(7)
        out = env.rollout(120, random_policy(3), break_when_any_done=False)
        env.close()
        return out

    a, b = run(), run()
    assert (a == b).all()


def test_new_episode_after_reset_differs(make_env):
    env = make_env(SHORT)
    env.set_seed(7)
    a = env.rollout(60, random_policy(), break_when_any_done=False)
    b = env.rollout(60, random_policy(), break_when_any_done=False)
    assert not torch.equal(a["next", "metrics"], b["next", "metrics"])


def _episode_metrics(env, policy):
    r = env.rollout(100000, policy, break_when_any_done=True)
    return metrics_dict(r["next", "metrics"]), r


def test_keep_lane_leaves_right_lane_avs_stuck_and_always_merge_merges(make_env):
    overrides = ["env.episode_s=150", "env.av_share=1.0", "env.time_to_teleport_s=-1", "env.max_agents=64"]
    env = make_env(overrides)
    env.set_seed(5)
    keep, _ = _episode_metrics(env, make_rule_policy("keep_lane"))
    env.close()
    env = make_env(overrides)
    env.set_seed(5)
    merge, _ = _episode_metrics(env, make_rule_policy("always_merge"))
    assert keep["stuck"].max() >= 1  # counted at the lane end
    assert keep["merges"].sum() == 0  # with every vehicle an AV and no lane-change decisions
    assert merge["stuck"].max() == 0
    assert merge["merges"].sum() > 10
    assert merge["arrived"].sum() > keep["arrived"].sum()


def test_lc2013_matches_plain_sumo_run(make_env, tmp_path):
    env = make_env(["env.control=lc2013", "env.episode_s=200"])
    env.set_seed(9)
    m, _ = _episode_metrics(env, make_rule_policy("lc2013"))
    seed = env.episode_seed
    route = env.route_file(seed)
    tripinfo = tmp_path / "trips.xml"
    end = m["sim_time"][-1].item()  # the last decision step may pass episode_s
    cmd = [
        *env.session.command,
        "--route-files",
        str(route),
        "--seed",
        str(seed),
        "--end",
        str(end),
        "--tripinfo-output",
        str(tripinfo),
    ]
    subprocess.run(cmd, check=True, capture_output=True)
    trips = ET.parse(tripinfo).getroot().findall("tripinfo")
    assert int(m["arrived"].sum()) == len(trips) > 20
    assert m["travel_time_sum"].sum().item() == pytest.approx(sum(float(t.get("duration")) for t in trips), rel=1e-4)


def test_traci_backend_gives_the_same_episode(make_env):
    env = make_env(["env.backend=traci", "env.episode_s=40"])
    env.set_seed(1)
    a = env.rollout(40, make_rule_policy("always_merge"), break_when_any_done=False)
    env.close()
    env = make_env(["env.episode_s=40"])
    env.set_seed(1)
    b = env.rollout(40, make_rule_policy("always_merge"), break_when_any_done=False)
    torch.testing.assert_close(a["next", "metrics"], b["next", "metrics"])


def test_env_pickles_and_close_is_idempotent(make_env):
    import pickle

    env = make_env(SHORT)
    env.reset()
    clone = pickle.loads(pickle.dumps(merge_rl.make_env(SHORT)))
    assert clone.observation_spec == env.observation_spec
    env.close()
    env.close(raise_if_closed=False)


def test_second_libsumo_env_in_one_process_is_refused(make_env):
    a = make_env(SHORT)
    a.reset()
    b = make_env(SHORT)
    with pytest.raises(RuntimeError, match="one simulation per process"):
        b.reset()


def test_held_avs_may_request_a_merge_only_within_their_hold_distance(make_env):
    """env.merge_hold_share=1: every AV reaches the lane end's R_c zone (within d) unmerged."""
    env = make_env(["env.episode_s=150", "env.demand=high"])
    env.set_seed(4)
    _, free = _episode_metrics(env, make_rule_policy("always_merge"))
    env.close()
    env = make_env(["env.episode_s=150", "env.demand=high", "env.merge_hold_share=1.0"])
    env.set_seed(4)
    m, held = _episode_metrics(env, make_rule_policy("always_merge"))
    d, L = env.config.reward.merge_threshold_m, env.road.approach_length_m
    for r in (free, held):
        ego, legal = r["agents", "ego"], r["agents", "action_mask"][..., 1]
        assert not (legal & (ego[..., 2] > 0.5)).any()  # never from the continuing lane
        assert (legal <= r["agents", "mask"]).all()
    dist = held["agents", "ego"][..., 1] * L
    legal = held["agents", "action_mask"][..., 1]
    assert legal.any() and (dist[legal] <= d + 1e-3).all()
    # the AVs that merged did so from within d: ending lane at t, continuing lane at t+1, same vehicle
    merged_from = []
    for t in range(held.shape[0] - 1):
        now, nxt = held[t]["agents"], held[t]["next", "agents"]
        flips = now["mask"] & nxt["mask"] & (now["ego"][:, 2] < 0.5) & (nxt["ego"][:, 2] > 0.5)
        merged_from += (now["ego"][flips, 1] * L).tolist()
    assert merged_from and max(merged_from) <= d + 1e-3
    free_dist = free["agents", "ego"][..., 1] * L
    assert (free_dist[free["agents", "action_mask"][..., 1]] > d).any()  # without holds: merges upstream
    assert m["merges"].sum() > 0
