"""Learning progress on a fixed probe: does the policy merge before its lane ends?

A training run's reward and entropy say how the policy does on its own rollouts, not whether it
has learned what matters most on a merge road: a vehicle on a lane that ends must leave it. The
probe holds the states of a drive in which the AVs never merge (the ``keep_lane`` rule drives; the
queue builds up at the lane end) on seeds held out from training, and keeps the decisions that
matter: AVs on a lane that must merge, with a legal merge, within ``d`` (``env.reward.merge_threshold_m``)
of their merge point. Training logs, after every update, the policy's mean P(merge) there
(``probe_p_merge``; 0.5 for the untrained uniform policy, 1.0 for ``always_merge``), the share of
those decisions with P(merge) >= 0.9 (``probe_decisive``) and their mean entropy (``probe_entropy``),
so that the time to a decisive policy reads off any run's scalars. For the merge action set only
(with ``env.actions=cooperative`` the merge request also means "move over").
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from merge_rl.actions import ACTION_SETS
from merge_rl.models.actor import ACTION_MASK_KEY
from merge_rl.observation_registry import EGO_DISTANCE as DISTANCE
from merge_rl.observation_registry import EGO_MERGED as MERGED

#: the merge request of the merge action set (the probe's action)
MERGE = ACTION_SETS["merge"].index("merge")
#: P(merge) from which a probe decision counts as decisive
DECISIVE = 0.9


def merge_decisions(td: TensorDictBase, approach_length_m: float, within_m: float) -> torch.Tensor:
    """``[*B, N]``: active AVs on a lane that must merge, merge legal, within ``within_m`` of their merge point."""
    ego = td.get(("agents", "ego"))
    return (
        td.get(("agents", "mask"))
        & td.get(ACTION_MASK_KEY)[..., MERGE]
        & (ego[..., MERGED] < 0.5)
        & (ego[..., DISTANCE] * approach_length_m <= within_m)
    )


def keep_lane_states(env, seeds, within_m: float, max_steps: int | None = None) -> TensorDictBase:
    """The steps of a ``keep_lane`` drive on each of ``seeds`` (at most ``max_steps`` each) that hold at
    least one probe decision: their ``("agents", ...)`` observations, with ``("agents","probe")`` ``[M, N]``
    marking the decisions. ``env`` is a ``MergeEnv``; the caller closes it."""
    from merge_rl.policies import make_rule_policy

    driver = make_rule_policy("keep_lane")
    length = env.config.road_model.approach_length_m
    keys = [("agents", k) for k in ("ego", "neighbours", "neighbour_mask", "mask", "action_mask")]
    steps = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for seed in seeds:
            env.set_seed(seed)
            r = env.rollout(max_steps or 10**7, driver, break_when_any_done=True).select(*keys)
            select = merge_decisions(r, length, within_m)
            r.set(("agents", "probe"), select)
            steps.append(r[select.any(-1)])
    return torch.cat(steps) if steps else None


@torch.no_grad()
def merge_probe(actor, states: TensorDictBase | None) -> dict[str, float]:
    """``probe_p_merge``, ``probe_decisive`` and ``probe_entropy`` of ``actor`` over the probe's
    decisions ({} for an empty probe)."""
    if states is None or not bool(states.get(("agents", "probe")).any()):
        return {}
    select = states.get(("agents", "probe"))
    dist = actor.get_dist(states.select(*actor.in_keys, strict=False))
    p_merge = dist.probs[..., MERGE][select]
    return {
        "probe_p_merge": float(p_merge.mean()),
        "probe_decisive": float((p_merge >= DECISIVE).float().mean()),
        "probe_entropy": float(dist.entropy()[select].mean()),
        "probe_decisions": int(select.sum()),
    }
