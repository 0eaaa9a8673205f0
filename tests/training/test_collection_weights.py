"""Local worker processes act with the learner's weights: the rollout policy's traced net in each
worker follows every weight push."""

import torch

from merge_rl.composition import compose
from merge_rl.envs import MergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.collection import batches


def _log_prob(actor, batch):
    decisions = batch.get(("agents", "mask")) & (batch.get(("agents", "action_mask")).sum(-1) > 1)
    with torch.no_grad():
        lp = actor.get_dist(batch.clone()).log_prob(batch.get(("agents", "action")))
    return lp[decisions], batch.get(("agents", "action_log_prob"))[decisions]


def test_local_workers_follow_the_learner_weights():
    cfg = compose(["experiment=smoke", "collector.workers=2"])
    torch.manual_seed(0)
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    counters = {"iteration": 0, "frames": 0}
    stream = batches(cfg, actor, counters)
    try:
        first = next(stream)
        ours, theirs = _log_prob(actor, first)
        assert len(ours) > 0
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)  # they ran our initial weights
        with torch.no_grad():  # what an optimisation step does: new weights, in place
            for p in actor.parameters():
                p.add_(torch.randn_like(p) * 0.3)
        counters.update(iteration=1, frames=first.numel())
        second = next(stream)  # weights are pushed before the next batch is collected
        ours, theirs = _log_prob(actor, second)
        assert len(ours) > 0
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)
    finally:
        stream.close()
