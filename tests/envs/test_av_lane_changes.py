"""Which lane changes SUMO keeps for an AV (``env.av_lane_changes``), on the real SUMO.

With ``sumo_off_merging`` an AV on a lane that need not merge makes SUMO's strategic, cooperative,
speed-gain and keep-right changes (mode 597), while on a merging lane every change stays the
policy's (mode 512): a speed-gain change out of an ending lane would be a merge the policy did not
decide. ``policy`` (the paper's) leaves SUMO none."""

from __future__ import annotations

import torch

from merge_rl import compose
from merge_rl.envs import MergeEnv
from merge_rl.envs.merge_env import RL_LANE_CHANGE_MODE, SUMO_OWN_LANE_CHANGE_MODE
from merge_rl.observation_registry import EGO_MERGED


def _modes(lane_changes: str, steps: int = 60):
    cfg = compose(["scenario=cooperative", "road=on_ramp", "env.episode_s=120", f"env.av_lane_changes={lane_changes}"])
    env = MergeEnv(cfg.env)
    by_lane, entered_merging = [], 0
    was_through: set[str] = set()
    try:
        env.set_seed(1000)
        td = env.reset()
        api = env.session.api
        for _ in range(steps):
            td["agents", "action"] = torch.zeros(env.n_slots, dtype=torch.int64)  # keep lane, cruise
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
    finally:
        env.close()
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
