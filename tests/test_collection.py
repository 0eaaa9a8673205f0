"""Training's collection with ``collector.overlap``: the workers collect while the learner optimises.

Real SUMO workers (``experiment=smoke``, 2 workers, 100 steps each per batch: its 60-step episodes
run across the batches' ends).
"""
from __future__ import annotations

import math
import re

import pytest
import torch

from merge_rl.config import ConfigError, compose
from merge_rl.envs import MergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.collection import batches


@pytest.fixture(scope="module")
def overlapped():
    """Three overlapped batches; after the first, every actor parameter is set to 0 (uniform logits)
    as an optimiser step would change them: the workers must get those weights."""
    cfg = compose(["experiment=smoke", "collector.overlap=true", "collector.frames_per_batch=200"])
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    stream = batches(cfg, actor, {"iteration": 0, "frames": 0})
    try:
        out = [next(stream)]
        with torch.no_grad():
            for p in actor.parameters():
                p.zero_()
        out += [next(stream), next(stream)]
    finally:
        stream.close()
    return out


def _two_way_log_probs(batch):
    """Log-probabilities of the decisions that had both actions legal."""
    both = batch.get(("agents", "mask")) & batch.get(("agents", "action_mask")).all(-1)
    return batch.get(("agents", "action_log_prob"))[both]


def test_each_row_continues_one_workers_trajectory_across_batches(overlapped):
    assert [b.shape for b in overlapped] == [torch.Size([2, 100])] * 3
    assert not torch.equal(overlapped[0][0].get(("agents", "ego")), overlapped[0][1].get(("agents", "ego")))
    continued = 0
    for before, after in zip(overlapped, overlapped[1:]):
        for w in range(2):
            if before[w, -1].get(("next", "done")).item():
                continue  # the next batch starts a new episode
            continued += 1
            for key in ("ego", "mask", "neighbours"):
                assert torch.equal(after[w, 0].get(("agents", key)), before[w, -1].get(("next", "agents", key))), (w, key)
    assert continued == 4  # at steps 100 and 200 of 60-step episodes


def test_a_batch_is_collected_under_the_weights_of_one_update_before(overlapped):
    """The second batch was being collected while the learner held the first: the old weights; the
    third under the new ones (pushed to each worker when it delivered the second)."""
    stale, fresh = _two_way_log_probs(overlapped[1]), _two_way_log_probs(overlapped[2])
    assert stale.numel() > 0 and fresh.numel() > 0
    assert not torch.allclose(stale, torch.full_like(stale, -math.log(2)), atol=1e-6)
    assert torch.allclose(fresh, torch.full_like(fresh, -math.log(2)), atol=1e-6)


def test_overlap_needs_a_batch_that_splits_evenly_over_the_workers():
    with pytest.raises(ConfigError, match=re.escape(
            "collector.frames_per_batch must be a multiple of collector.workers=2 with collector.overlap=true")):
        compose(["collector.overlap=true", "collector.frames_per_batch=241"])
