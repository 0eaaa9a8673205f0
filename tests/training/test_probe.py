"""The learning-progress probe: which decisions it keeps (pure), what it reports, and its states on SUMO."""

import pytest
import torch
from tensordict import TensorDict

from merge_rl.composition import compose
from merge_rl.models import ModelSizes, make_actor
from merge_rl.training.probe import DECISIVE, keep_lane_states, merge_decisions, merge_probe

E, F, K, N = 3, 4, 5, 4


def states(seed=0, steps=6):
    g = torch.Generator().manual_seed(seed)
    ego = torch.rand(steps, N, E, generator=g)
    mask = torch.ones(steps, N, dtype=torch.bool)
    legal = torch.ones(steps, N, 2, dtype=torch.bool)
    return TensorDict(
        {
            "agents": TensorDict(
                {
                    "ego": ego,
                    "neighbours": torch.randn(steps, N, K, F, generator=g),
                    "neighbour_mask": torch.rand(steps, N, K, generator=g) > 0.5,
                    "mask": mask,
                    "action_mask": legal,
                },
                [steps, N],
            )
        },
        [steps],
    )


def test_probe_keeps_active_unmerged_agents_with_a_legal_merge_within_d():
    td = states()
    a = td["agents"]
    a["ego"][..., 1] = torch.tensor([0.1, 0.5, 0.2, 0.9])  # x 300 m: 30, 150, 60, 270 m to the merge point
    a["ego"][..., 2] = torch.tensor([0.0, 0.0, 1.0, 0.0])  # slot 2 merged
    a["mask"][0, 0] = False
    a["action_mask"][1, 0, 1] = False  # merge not legal there
    keep = merge_decisions(td, approach_length_m=300.0, within_m=100.0)
    expected = torch.zeros(6, N, dtype=torch.bool)
    expected[:, 0] = True
    expected[0, 0] = expected[1, 0] = False
    assert torch.equal(keep, expected)


def test_probe_reports_mean_p_merge_decisive_share_and_entropy():
    torch.manual_seed(0)
    actor = make_actor(ModelSizes(E, F, hidden=16, heads=4))
    td = states(steps=30)
    select = torch.rand(30, N) > 0.5
    td["agents", "probe"] = select
    out = merge_probe(actor, td)
    with torch.no_grad():
        dist = actor.get_dist(td)
    p = dist.probs[..., 1][select]
    assert out["probe_decisions"] == int(select.sum())
    assert out["probe_p_merge"] == pytest.approx(float(p.mean()))
    assert out["probe_decisive"] == pytest.approx(float((p >= DECISIVE).float().mean()))
    assert out["probe_entropy"] == pytest.approx(float(dist.entropy()[select].mean()))
    td["agents", "probe"] = torch.zeros(30, N, dtype=torch.bool)
    assert merge_probe(actor, td) == {} and merge_probe(actor, None) == {}


def test_keep_lane_states_hold_queue_decisions_at_the_lane_end_on_sumo():
    from merge_rl.envs import MergeEnv

    cfg = compose(["env.episode_s=120"])
    env = MergeEnv(cfg.env)
    try:
        td = keep_lane_states(env, [910], within_m=cfg.env.reward.merge_threshold_m)
    finally:
        env.close()
    select = td["agents", "probe"]
    assert select.any(-1).all() and int(select.sum()) > 20  # a queue builds behind AVs that never merge
    ego = td["agents", "ego"][select]
    assert (ego[:, 2] < 0.5).all() and (ego[:, 1] * cfg.env.road_model.approach_length_m <= 100.0 + 1e-6).all()
    assert td["agents", "action_mask"][select][:, 1].all()
