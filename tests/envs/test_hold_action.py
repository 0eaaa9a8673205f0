"""The hold (``env.actions=cooperative_hold``), on the real SUMO: one decision keeps an ending-lane AV
in its lane over the next ``env.hold_action_m`` metres, after which its merge is legal again; it is
never legal where that stretch would reach the lane's end."""

from __future__ import annotations

import numpy as np
import torch

from merge_rl import compose
from merge_rl.actions import action_set
from merge_rl.envs import MergeEnv

HOLD_M = 80.0


def test_a_hold_makes_the_merge_illegal_over_its_stretch_and_never_outlasts_the_lane():
    cfg = compose(
        ["scenario=cooperative", "env.actions=cooperative_hold", "env.av_lane_changes=sumo_merges"]
        + [f"env.hold_action_m={HOLD_M}", "env.episode_s=150"]
    )
    acts = action_set("cooperative_hold")
    hold, merge = acts.index("hold"), acts.index("merge")
    env = MergeEnv(cfg.env)
    held_from: dict[str, float] = {}  # AV -> the distance it held at (its first hold)
    checked = legal_again = 0
    try:
        env.set_seed(1000)
        td = env.reset()
        for _ in range(90):
            mask = td["agents", "action_mask"]
            ep = env.episode
            occupied = dict(env.slots.occupied())
            for slot, vid in occupied.items():
                d = ep.distance_m[slot]
                assert not mask[slot, hold] or d - HOLD_M >= cfg.env.stuck_distance_m  # no hold into the lane end
                if vid in held_from:
                    start = held_from[vid]
                    if d > start - HOLD_M + 1e-6:  # still inside its stretch: no merge, no second hold
                        assert not mask[slot, merge] and not mask[slot, hold]
                        checked += 1
                    elif mask[slot, merge]:
                        legal_again += 1
            # each ending-lane AV holds once where it may, then merges where it may
            action = torch.zeros(env.n_slots, dtype=torch.int64)
            for slot, vid in occupied.items():
                if mask[slot, hold] and vid not in held_from:
                    action[slot] = hold
                    held_from[vid] = float(ep.distance_m[slot])
                elif mask[slot, merge] and vid in held_from:
                    action[slot] = merge
            td["agents", "action"] = action
            td = env.step(td)["next"]
            if td["done"].any():
                break
    finally:
        env.close()
    assert len(held_from) >= 3 and checked > 0 and legal_again > 0
    assert np.all(np.array(list(held_from.values())) >= HOLD_M + cfg.env.stuck_distance_m)


def test_the_hold_set_is_the_cooperative_set_and_a_hold():
    coop, ext = action_set("cooperative"), action_set("cooperative_hold")
    assert ext.names == (*coop.names, "hold") and ext.hold_actions == (4,)
    assert (ext.table == coop.table).all()  # the rules' table: a hold is no (change, ease off) pair
    assert ext.change_actions == coop.change_actions and ext.ease_actions == coop.ease_actions


def test_a_hold_must_be_legal_by_the_hold_rule_and_only_a_hold():
    import pytest

    from merge_rl.actions import HOLD, WHERE_HOLD, Action

    with pytest.raises(ValueError, match="hold"):
        Action("hold", HOLD)
    with pytest.raises(ValueError, match="hold"):
        Action("keep", legal=WHERE_HOLD)
