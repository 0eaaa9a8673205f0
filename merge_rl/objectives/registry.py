"""The algorithm registry: name -> its config dataclass and its loss builder.

Adding an algorithm is one module and one yaml. The module defines a config dataclass (a
subclass of :class:`~merge_rl.config.AlgoConfig` whose ``name`` defaults to the algorithm's name,
holding what belongs to that algorithm alone) and ``build_loss(actor, algo, dims, model)``, and
calls :func:`register`; ``conf/algo/<name>.yaml`` starts from the schema that :func:`register`
stores in Hydra's ConfigStore (``defaults: [<name>_schema, _self_]``). The actor is the same for
every algorithm; :func:`build_learner` is the one place where an actor and its loss are built.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

from hydra.core.config_store import ConfigStore
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule

from merge_rl.config import AlgoConfig, Config, ConfigError, CriticLoss, GroupReward, ModelConfig
from merge_rl.models import ModelSizes, make_actor


@dataclass(frozen=True)
class EnvDims:
    """The sizes a model is built from, read from an env's specs (:func:`env_dims`)."""

    ego_dim: int
    neighbour_dim: int
    n_actions: int
    n_slots: int


def env_dims(env: EnvBase) -> EnvDims:
    """Sizes from ``env``'s specs: any env of the agent-slot key contract (SUMO or synthetic)."""
    obs = env.observation_spec["agents"]
    action = env.full_action_spec["agents", "action"]
    return EnvDims(
        ego_dim=obs["ego"].shape[-1],
        neighbour_dim=obs["neighbours"].shape[-1],
        n_actions=int(action.space.n),
        n_slots=obs["mask"].shape[-1],
    )


def model_sizes(dims: EnvDims, model: ModelConfig) -> ModelSizes:
    """The sizes of every model of a run: the env's input and action sizes, the config's widths."""
    return ModelSizes(
        dims.ego_dim, dims.neighbour_dim, model.hidden, model.heads, dims.n_actions, model.neighbour_hidden
    )


BuildLoss = Callable[[TensorDictModule, AlgoConfig, EnvDims, ModelConfig], LossModule]


@dataclass(frozen=True)
class Algorithm:
    name: str
    config: type[AlgoConfig]
    build_loss: BuildLoss


ALGORITHMS: dict[str, Algorithm] = {}


def register(config: type[AlgoConfig], build_loss: BuildLoss) -> Algorithm:
    """Register the algorithm named by ``config``'s default ``name``; returns its entry."""
    name = config.__dataclass_fields__["name"].default
    if not isinstance(name, str) or not name:
        raise TypeError(f"{config.__name__}.name must default to the algorithm's name")
    entry = ALGORITHMS[name] = Algorithm(name, config, build_loss)
    ConfigStore.instance().store(group="algo", name=f"{name}_schema", node=config)
    return entry


def algorithm(name: str) -> Algorithm:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ConfigError(
            f"algo.name must be one of {sorted(ALGORITHMS)} (registered algorithms), got {name!r}"
        ) from None


def algo_config(algo: AlgoConfig) -> AlgoConfig:
    """``algo`` as its algorithm's own config class (a bare :class:`AlgoConfig`, as ``Config()``
    built in Python holds, gets that class's defaults for the fields it lacks)."""
    cls = algorithm(algo.name).config
    if isinstance(algo, cls):
        return algo
    return cls(**{f.name: getattr(algo, f.name) for f in dataclasses.fields(algo)})


#: The shared loss arguments that are the algo config's fields of the same name, as they are.
PPO_LOSS_FIELDS = ("clip_epsilon", "entropy_coeff", "critic_coeff", "gamma", "lmbda", "clip_value")


def ppo_loss_kwargs(algo: AlgoConfig) -> dict:
    """The loss arguments every registered (PPO-family) algorithm shares: :data:`PPO_LOSS_FIELDS`,
    then the ones the loss takes in another form than the config holds them."""
    return {
        **{name: getattr(algo, name) for name in PPO_LOSS_FIELDS},
        "group_reward": GroupReward(algo.group_reward).value,
        "reward_scale": algo.effective_reward_scale,
        "value_norm": bool(algo.value_norm),
        "loss_critic_type": CriticLoss(algo.critic_loss).value,
    }


def build_learner(cfg: Config, env: EnvBase) -> tuple[TensorDictModule, LossModule]:
    """``(actor, loss)`` of ``cfg.algo``, sized from ``env``'s specs (no SUMO starts)."""
    algo = algo_config(cfg.algo)
    dims = env_dims(env)
    prior = cfg.model.initial_action_logits
    if prior is not None and len(prior) != dims.n_actions:
        raise ConfigError(
            f"model.initial_action_logits has {len(prior)} values, the env has {dims.n_actions} "
            "actions: give one logit per action"
        )
    actor = make_actor(model_sizes(dims, cfg.model), initial_logits=prior, output_scale=cfg.model.initial_output_scale)
    return actor, algorithm(algo.name).build_loss(actor, algo, dims, cfg.model)
