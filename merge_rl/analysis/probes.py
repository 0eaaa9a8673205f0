"""What a trained policy does where its action matters: its probabilities at every decision of a
drive, by lane and distance to the merge point.

One probe (:func:`probe`) for both action sets: the policy's own sampled rollouts (``states="own"``)
or the states of a drive in which the ``keep_lane`` rule drives and the policy is only asked
(``states="keep_lane"``: queues at the lane end, which the policy's own rollouts rarely reach), on
given seeds. Per decision of an active AV it keeps the lane (ending: a lane that must merge, ego's
merged flag 0), whether a merge request is legal, the distance to the merge point (ego feature 1 x
its scale: the road's approach length, or the view's fixed one), the actor's probabilities over the
actions and their entropy, and, for a policy trained with ``env.merge_broadcast_m``, the merge
area's broadcast mean speed.

Read off it: :func:`right_lane` (the merge action set: P(merge) and entropy of the legal merge
requests on an ending lane; ``experiments/merge_probability.py``, ``experiments/learning_curves.py``),
:func:`cooperative` (the cooperative action set: P(merge request) = the sum over its lane-change
actions, P(ease off) = the sum over its ease-off actions (:mod:`merge_rl.actions`);
``experiments/cooperative_behaviour.py``) and :func:`behaviour_row` (the latter per
distance band, one row per run: ``experiments/fair_comparison.py behaviour``).
"""

from __future__ import annotations

import torch

from merge_rl.actions import ACTION_SETS
from merge_rl.observation_registry import EGO_BROADCAST as BROADCAST
from merge_rl.observation_registry import EGO_DISTANCE as DISTANCE
from merge_rl.observation_registry import EGO_MERGED as MERGED
from merge_rl.observation_registry import OBSERVATIONS

STATES = ("own", "keep_lane")
MERGE_SET, COOPERATIVE_SET = ACTION_SETS["merge"], ACTION_SETS["cooperative"]


def probability(probs: torch.Tensor, actions) -> torch.Tensor:
    """``probs[..., a]`` summed over the indices ``actions``, in their order."""
    return sum(probs[..., a] for a in actions)


def probe(actor, env, seeds, states: str = "own") -> dict:
    """Every decision of an active AV over ``seeds`` (see the module docstring): ``ending``,
    ``merge_legal`` [K] bool, ``distance`` [K] m, ``probs`` [K, actions], ``entropy`` [K] nats,
    ``broadcast`` [K] m/s or None, and ``length_m`` (the distance column's scale). ``env`` is a
    ``MergeEnv``; the caller closes it."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from merge_rl.policies import make_rule_policy

    if states not in STATES:
        raise ValueError(f"states must be one of {STATES}, got {states!r}")
    driver = actor if states == "own" else make_rule_policy("keep_lane")
    # ego's distance column x this = metres: the view's own scale (a fixed one, the general view), else the road's
    length = OBSERVATIONS[env.config.observation].distance_scale_m or env.config.road_model.approach_length_m
    change = env.action_set.change_actions[0]  # its mask column: where the lane change is legal
    out = {k: [] for k in ("ending", "merge_legal", "distance", "probs", "entropy", "broadcast")}
    for seed in seeds:
        env.set_seed(seed)
        torch.manual_seed(seed)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            r = env.rollout(10_000, driver, break_when_any_done=True)
            if states != "own":
                r = actor(r.exclude(("agents", "action")))  # ask the policy on the rule's states
            dist = actor.get_dist(r)
        active, ego = r["agents", "mask"], r["agents", "ego"]
        # on a lane that must merge (the merged flag: a move over is legal on continuing lanes too)
        out["ending"].append(ego[..., MERGED][active] < 0.5)
        out["merge_legal"].append(r["agents", "action_mask"][..., change][active])
        out["distance"].append(ego[..., DISTANCE][active] * length)
        out["probs"].append(dist.probs[active])
        out["entropy"].append(dist.entropy()[active])
        if ego.shape[-1] > BROADCAST:  # env.merge_broadcast_m: the merge area's speed / limit
            out["broadcast"].append(ego[..., BROADCAST][active] * env.config.speed_limit_mps)
    holds = env.action_set.hold_actions  # env.actions=cooperative_hold: the hold's index
    return {**{k: torch.cat(v) if v else None for k, v in out.items()}, "length_m": length, "holds": holds}


def right_lane(data: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(p_merge, entropy, distance_m)`` of the probe's legal merge requests on an ending lane (the
    merge action set: its lane change requests the merge)."""
    sel = data["ending"] & data["merge_legal"]
    return probability(data["probs"], MERGE_SET.change_actions)[sel], data["entropy"][sel], data["distance"][sel]


def cooperative(data: dict) -> dict:
    """The probe in the cooperative action set's terms (keep, merge, keep and ease off, merge and
    ease off): ``ending``, ``distance``, ``p_merge`` (its lane-change actions), ``p_ease`` (its
    ease-off actions), ``entropy``, ``broadcast`` per decision and ``length_m``; with a hold
    (``env.actions=cooperative_hold``, which opens with the same four) also ``p_hold`` and
    ``merge_legal``, else ``p_hold`` None."""
    probs, holds = data["probs"], data.get("holds", ())
    keep = ("ending", "distance", "entropy", "broadcast", "length_m", "merge_legal")
    return {
        **{k: data[k] for k in keep},
        "p_merge": probability(probs, COOPERATIVE_SET.change_actions),
        "p_ease": probability(probs, COOPERATIVE_SET.ease_actions),
        "p_hold": probability(probs, holds) if holds else None,
    }


#: :func:`behaviour_row`'s bands of the distance to the merge point [m]
BEHAVIOUR_BANDS_M = ((0.0, 50.0), (50.0, 150.0), (150.0, float("inf")))


def behaviour_row(data: dict) -> dict[str, float]:
    """From :func:`cooperative`'s per-decision tensors: mean P(merge request) of the AVs on an ending
    lane per :data:`BEHAVIOUR_BANDS_M` band, mean P(ease off) on the ending and on the continuing lanes
    (NaN where the run had no decision there)."""
    ending, dist = data["ending"], data["distance"]
    row = {}
    for lo, hi in BEHAVIOUR_BANDS_M:
        sel = ending & (dist >= lo) & (dist < hi)
        row[f"p_merge_{lo:.0f}_{hi:.0f}"] = float(data["p_merge"][sel].mean()) if sel.any() else float("nan")
    for lane, sel in (("ending", ending), ("continuing", ~ending)):
        row[f"p_ease_{lane}"] = float(data["p_ease"][sel].mean()) if sel.any() else float("nan")
    row["decisions"] = int(ending.numel())
    return row


def behaviour_table(rows: dict[str, dict], seeds) -> str:
    """Markdown of :func:`behaviour_row`'s rows (one per run, sampled rollouts at high demand on
    ``seeds``); a band where no AV of a run was left reads "none there"."""
    bands = [f"{lo:.0f}-{hi:.0f} m".replace("-inf m", " m+") for lo, hi in BEHAVIOUR_BANDS_M]
    lines = [
        f"Each run's chosen checkpoint, its own sampled rollouts at high demand, seeds {list(seeds)}"
        " (none there: no decision of the run in that band or lane).",
        "",
        "| run | " + " | ".join(f"P(merge) {b}" for b in bands) + " | P(ease off) ending | P(ease off) continuing |",
        "|---|" + "---|" * (len(bands) + 2),
    ]
    for name, r in rows.items():
        merge = [r[f"p_merge_{lo:.0f}_{hi:.0f}"] for lo, hi in BEHAVIOUR_BANDS_M]
        ease = [r["p_ease_ending"], r["p_ease_continuing"]]
        lines.append(
            f"| {name} | " + " | ".join(f"{v:.3f}" if v == v else "none there" for v in [*merge, *ease]) + " |"
        )
    return "\n".join(lines) + "\n"
