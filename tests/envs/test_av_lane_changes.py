"""Which lane changes SUMO keeps for an AV (``env.av_lane_changes``), on the real SUMO.

With ``sumo_off_merging`` an AV on a lane that need not merge makes SUMO's strategic, cooperative,
speed-gain and keep-right changes (mode 597), while on a merging lane every change stays the
policy's (mode 512): a speed-gain change out of an ending lane would be a merge the policy did not
decide. ``sumo_merges`` hands that merge to SUMO too, but only while the policy's action allows it
(597), holding the AV in its lane otherwise (512). ``policy`` (the paper's) leaves SUMO none."""

from __future__ import annotations

import torch

from merge_rl import compose
from merge_rl.envs import MergeEnv
from merge_rl.envs.merge_env import RL_LANE_CHANGE_MODE, SUMO_OWN_LANE_CHANGE_MODE
from merge_rl.observation_registry import EGO_MERGED

MERGE = 1  # the cooperative set's merge (and cruise)


def _modes(lane_changes: str, steps: int = 60, merge: bool = False, with_merged: bool = False):
    """Per AV-step on the road (merging lane?, lane-change mode); the AVs SUMO moved onto a merging lane;
    with ``with_merged`` also the AVs that left a merging lane for a continuing one. The action: keep
    lane (or, with ``merge``, merge where legal), cruise."""
    cfg = compose(
        ["scenario=cooperative", "road=on_ramp", "env.episode_s=120", "env.max_agents=64"]
        + [f"env.av_lane_changes={lane_changes}"]
    )
    env = MergeEnv(cfg.env)
    by_lane, entered_merging = [], 0
    was_through: set[str] = set()
    was_merging: set[str] = set()
    merged: set[str] = set()
    try:
        env.set_seed(1000)
        td = env.reset()
        api = env.session.api
        for _ in range(steps):
            action = torch.zeros(env.n_slots, dtype=torch.int64)  # keep lane, cruise
            if merge:
                action[td["agents", "action_mask"][:, MERGE]] = MERGE
            td["agents", "action"] = action
            td = env.step(td)["next"]
            for vid in api.vehicle.getIDList():
                if not vid.startswith("av.") or api.vehicle.getLaneID(vid) not in env.road.lanes:
                    continue
                lane = env.road.lanes[api.vehicle.getLaneID(vid)]
                if lane.kind == "internal":
                    continue
                by_lane.append((lane.merging, api.vehicle.getLaneChangeMode(vid)))
                if lane.merging and vid in was_through:
                    entered_merging += 1
                if not lane.merging:
                    was_through.add(vid)
                    if vid in was_merging:
                        merged.add(vid)
                else:
                    was_merging.add(vid)
    finally:
        env.close()
    if with_merged:
        return by_lane, entered_merging, merged
    return by_lane, entered_merging


def test_sumo_keeps_its_own_changes_only_off_merging_lanes():
    by_lane, entered = _modes("sumo_off_merging")
    through = {m for merging, m in by_lane if not merging}
    merging = {m for merging, m in by_lane if merging}
    assert through == {SUMO_OWN_LANE_CHANGE_MODE} and merging == {RL_LANE_CHANGE_MODE}
    assert entered == 0  # SUMO never moves an AV onto a lane that must merge


def test_the_paper_leaves_sumo_no_lane_change():
    by_lane, _ = _modes("policy", steps=30)
    assert {m for _, m in by_lane} == {RL_LANE_CHANGE_MODE}


def test_off_merging_lanes_the_move_over_is_sumos_not_an_action():
    from merge_rl.actions import action_set

    changes = torch.as_tensor(action_set("cooperative").changes_lane)
    seen = {}
    for lane_changes in ("policy", "sumo_off_merging"):
        cfg = compose(
            ["scenario=cooperative", "road=on_ramp", "env.episode_s=60", f"env.av_lane_changes={lane_changes}"]
        )
        env = MergeEnv(cfg.env)
        try:
            env.set_seed(1000)
            r = env.rollout(40, break_when_any_done=True)
        finally:
            env.close()
        live = r["next", "agents", "mask"] & (
            r["next", "agents", "ego"][..., EGO_MERGED] > 0.5
        )  # AVs off merging lanes
        seen[lane_changes] = r["next", "agents", "action_mask"][live][:, changes].any().item()
    assert seen == {"policy": True, "sumo_off_merging": False}


def test_sumo_merges_an_av_only_while_its_action_allows_it():
    held, entered, merged = _modes("sumo_merges", with_merged=True)  # every AV keeps its lane
    assert {m for merging, m in held if merging} == {RL_LANE_CHANGE_MODE}
    assert {m for merging, m in held if not merging} == {SUMO_OWN_LANE_CHANGE_MODE}
    assert entered == 0 and not merged  # held: no AV leaves the merging lane
    allowed, entered, merged = _modes("sumo_merges", merge=True, with_merged=True)
    assert SUMO_OWN_LANE_CHANGE_MODE in {m for merging, m in allowed if merging}
    assert entered == 0 and merged  # allowed: SUMO's own strategic change merges them
