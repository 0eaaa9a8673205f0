"""Fine-tuning (``init=``): a run starts from another run's learned weights, with its own optimiser."""

from __future__ import annotations

import pytest
import torch

from merge_rl import compose
from merge_rl.config import ConfigError
from merge_rl.envs import MergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import learner_checkpoint
from merge_rl.training.resume import start_from
from merge_rl.training.update import make_optimiser


def _learner(overrides, tmp_path):
    cfg = compose(overrides)
    actor, loss = build_learner(cfg, MergeEnv(cfg.env))
    optimiser, scheduler = make_optimiser(loss, cfg.algo, n_iterations=10)
    checkpoint, _ = learner_checkpoint(cfg, tmp_path, loss, optimiser, scheduler)
    return cfg, loss, optimiser, checkpoint


def test_init_loads_the_weights_and_leaves_the_optimiser_fresh(tmp_path):
    cfg, loss, optimiser, checkpoint = _learner(["experiment=cooperative", "init=pretrained/cooperative"], tmp_path)
    before = {k: v.clone() for k, v in loss.state_dict().items()}
    path = start_from(cfg, checkpoint)
    after = loss.state_dict()
    assert path.exists()
    changed = [k for k in after if not torch.equal(before[k], after[k])]
    assert any("actor" in k for k in changed) and any("critic" in k for k in changed)
    assert not optimiser.state  # no Adam moments carried over
    _, again, _, checkpoint2 = _learner(
        ["experiment=cooperative", "init=pretrained/cooperative", "seed=7"], tmp_path / "b"
    )
    start_from(cfg, checkpoint2)
    assert all(torch.equal(after[k], v) for k, v in again.state_dict().items())  # the same weights, any seed


def test_init_with_other_shapes_is_one_config_error(tmp_path):
    cfg, _, _, checkpoint = _learner(["experiment=general", "init=pretrained/cooperative"], tmp_path)
    with pytest.raises(ConfigError, match="init: checkpoint .* other shapes"):
        start_from(cfg, checkpoint)


def test_init_and_resume_exclude_each_other():
    with pytest.raises(ConfigError, match="init"):
        compose(["init=pretrained/cooperative", "resume=runs/x"])
