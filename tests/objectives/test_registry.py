"""The algorithm registry: adding an algorithm is one module (here: this file) and one yaml."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch

import merge_rl
from merge_rl.composition import compose
from merge_rl.config import AlgoConfig, ConfigError
from merge_rl.envs import MergeEnv
from merge_rl.models import DEFAULT_SIZES
from merge_rl.objectives import ALGORITHMS, IPPOConfig, MAPPOConfig, POCAConfig, POCALoss, register
from merge_rl.objectives.ppo_baselines import MergeIPPOLoss, make_ippo_loss
from merge_rl.objectives.registry import algo_config, build_learner, env_dims, model_sizes, ppo_loss_kwargs
from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint
from merge_rl.training.loop import train
from merge_rl.training.policy import load_policy


@dataclass
class ToyConfig(AlgoConfig):
    """A toy algorithm: IPPO whose entropy bonus has its own coefficient."""

    name: str = "toy"
    toy_entropy_coeff: float = 0.05


def build_toy_loss(actor, algo: ToyConfig, dims, model):
    kwargs = {**ppo_loss_kwargs(algo), "entropy_coeff": algo.toy_entropy_coeff}
    return make_ippo_loss(actor, model_sizes(dims, model), **kwargs)


@pytest.fixture
def toy():
    entry = register(ToyConfig, build_toy_loss)
    yield entry
    ALGORITHMS.pop("toy")


def test_the_shipped_algorithms_compose_as_their_own_config_classes():
    assert {"poca", "mappo", "ippo"} <= set(ALGORITHMS)
    assert type(compose([]).algo) is POCAConfig
    assert type(compose(["algo=mappo"]).algo) is MAPPOConfig
    assert type(compose(["algo=ippo"]).algo) is IPPOConfig
    assert compose(["algo.baseline_coeff=0.25"]).algo.baseline_coeff == 0.25
    with pytest.raises(Exception, match="baseline_coeff"):  # POCA's alone
        compose(["algo=ippo", "algo.baseline_coeff=0.25"])


def test_a_bare_algo_config_becomes_its_algorithms_class_and_unknown_names_are_refused():
    assert type(algo_config(AlgoConfig(name="poca"))) is POCAConfig
    with pytest.raises(ConfigError, match="algo.name must be one of"):
        algo_config(AlgoConfig(name="sac"))


def test_a_toy_algorithm_registered_here_composes_trains_one_smoke_iteration_and_loads(toy, tmp_path):
    cfg = compose(
        [
            "algo=toy_schema",
            "experiment=smoke",
            "collector.workers=1",
            "collector.total_frames=240",
            "logger.eval_every=0",
            "algo.toy_entropy_coeff=0.02",
            f"run_dir={tmp_path}",
        ]
    )
    assert type(cfg.algo) is ToyConfig and cfg.algo.toy_entropy_coeff == 0.02
    out = train(cfg)
    assert out["history"]["loss"] and all(torch.isfinite(torch.tensor(out["history"]["loss"])))
    ckpt = resolve_checkpoint(tmp_path, "latest")
    assert type(checkpoint_config(ckpt).algo) is ToyConfig  # the checkpoint's config is read back as the toy's
    actor = load_policy(tmp_path)
    env = merge_rl.make_env(["experiment=smoke"])
    try:
        action = actor(env.reset())["agents", "action"]
    finally:
        env.close()
    assert action.shape == (env.n_slots,) and action.dtype == torch.long  # the toy's actor acts
    _, loss = build_learner(cfg, merge_rl.make_env(["experiment=smoke"]))
    assert isinstance(loss, MergeIPPOLoss) and float(loss.entropy_coeff) == pytest.approx(0.02)


def test_a_model_built_with_the_default_sizes_is_the_default_runs():
    cfg = compose([])
    assert model_sizes(env_dims(MergeEnv(cfg.env)), cfg.model) == DEFAULT_SIZES


def test_poca_is_built_with_its_baseline_coefficient():
    from merge_rl.envs.synthetic import SyntheticMergeEnv

    _, loss = build_learner(
        compose(["algo.baseline_coeff=0.25", "model.hidden=16", "model.heads=2"]), SyntheticMergeEnv(2, 4)
    )
    assert isinstance(loss, POCALoss) and float(loss.baseline_coeff) == 0.25


def test_the_initial_output_scale_must_be_in_0_1():
    for bad in ("0", "1.5", "-0.1"):
        with pytest.raises(ConfigError, match="model.initial_output_scale"):
            compose([f"model.initial_output_scale={bad}"])


def test_initial_action_logits_must_match_the_env_actions():
    from merge_rl.envs import MergeEnv

    cfg = compose(["model.initial_action_logits=[0,1,2]"])
    with pytest.raises(ConfigError, match="model.initial_action_logits has 3 values, the env has 2 actions"):
        build_learner(cfg, MergeEnv(cfg.env))
