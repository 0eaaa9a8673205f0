"""The learner's configs: the PPO-family hyper-parameters every algorithm shares (:class:`AlgoConfig`)
and the networks (:class:`ModelConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Optional

from merge_rl.config.checks import check, finite, fraction, integer, one_of, positive


class GroupReward(str, Enum):
    mean = "mean"  # the mean of the active agents' rewards, shared by all (default)
    sum = "sum"  # their sum
    own_plus_mean = "own_plus_mean"  # each agent's own reward plus the mean (ML-Agents' POCA)
    none = "none"  # each agent's own reward alone (MAPPO / IPPO: POCA's group value needs a group reward)


class Leavers(str, Enum):
    """What an agent that leaves the zone gets as its last target (MAPPO / IPPO; POCA bootstraps it
    from the group value). ``merge_rl.objectives.ppo_baselines`` describes each."""

    group_value = "group_value"  # bootstrapped from the value of the state it left (POCA's rule)
    team_return = "team_return"  # the team's return goes on until the episode ends (Yu et al. 2022)
    absorbing = "absorbing"  # a zero bootstrap: its return stops when it leaves


class Advantage(str, Enum):
    """POCA's advantage reference (``algo.advantage``)."""

    counterfactual = "counterfactual"  # A_i = G_i - b_i(s, a_-i), MA-POCA's counterfactual baseline
    group_value = "group_value"  # A_i = G_i - V(s): the ablation without the baseline


class CriticLoss(str, Enum):
    l2 = "l2"  # mean squared error (ML-Agents, TorchRL's default)
    smooth_l1 = "smooth_l1"  # Huber (MAPPO's reference code, delta 1 on the normalised target under value_norm)


class LRSchedule(str, Enum):
    constant = "constant"  # ML-Agents' POCA
    linear = "linear"  # decays to 0 over the run


@dataclass
class AlgoConfig:
    """PPO-family hyper-parameters shared by every registered algorithm.

    Each algorithm subclasses this in its own module (``merge_rl.objectives.poca.POCAConfig``, ...),
    adds what belongs to it alone, and registers it (:mod:`merge_rl.objectives.registry`); ``name``
    picks the algorithm.
    """

    name: str = "poca"  # a registered algorithm (merge_rl.objectives.ALGORITHMS)
    lr: float = 3e-4
    clip_epsilon: float = 0.2
    gamma: float = 0.99
    lmbda: float = 0.95
    epochs: int = 3
    # 256 env steps (~1,300 agent-steps at medium demand) per minibatch: 8 minibatches x 3 epochs
    # per 2,048-step batch, as ML-Agents' POCA configs (buffer ~10k, batch ~1k agent-steps)
    minibatch_size: int = 256  # env steps (each holding all agent slots) per minibatch
    entropy_coeff: float = 5e-3
    critic_coeff: float = 0.5
    clip_value: Optional[float] = None  # value-clip radius (None: off; targets are O(1) after reward_scale)
    max_grad_norm: float = 0.5  # gradient-norm clip, applied to actor and critic separately
    group_reward: GroupReward = GroupReward.mean
    # the critic's targets and predictions scaled by running statistics of the targets (TorchRL's
    # PopArtValueNorm, the normaliser of MAPPO's reference code) before the regression loss
    value_norm: bool = False
    critic_loss: CriticLoss = CriticLoss.l2
    reward_scale: Optional[float] = None  # factor on rewards before the targets; None = 1 - gamma
    lr_schedule: LRSchedule = LRSchedule.constant
    max_faulty_iterations: int = 3  # consecutive iterations with skipped (non-finite) steps before stopping

    def validate(self, prefix: str = "algo") -> None:
        for name in ("lr", "clip_epsilon", "max_grad_norm"):
            positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("gamma", "lmbda"):
            fraction(f"{prefix}.{name}", getattr(self, name))
        for name in ("epochs", "minibatch_size", "max_faulty_iterations"):
            integer(f"{prefix}.{name}", getattr(self, name))
        for name in ("entropy_coeff", "critic_coeff"):
            finite(f"{prefix}.{name}", getattr(self, name))
        check(
            isinstance(self.name, str) and self.name != "",
            f"{prefix}.name",
            "must name a registered algorithm",
            self.name,
        )
        own = type(self).__dataclass_fields__["name"].default
        if type(self) is not AlgoConfig:  # an algorithm's own config (registered subclass)
            check(
                self.name == own,
                f"{prefix}.name",
                f"must be {own!r}, the algorithm of this config (choose an algorithm with algo=<name>, conf/algo/)",
                self.name,
            )
        one_of(f"{prefix}.group_reward", self.group_reward, GroupReward)
        one_of(f"{prefix}.critic_loss", self.critic_loss, CriticLoss)
        check(isinstance(self.value_norm, bool), f"{prefix}.value_norm", "must be true or false", self.value_norm)
        if self.clip_value is not None:
            positive(f"{prefix}.clip_value", self.clip_value)
        one_of(f"{prefix}.lr_schedule", self.lr_schedule, LRSchedule)
        if self.reward_scale is not None:
            positive(f"{prefix}.reward_scale", self.reward_scale)

    def __post_init__(self) -> None:
        self.validate()

    @property
    def effective_reward_scale(self) -> float:
        """``reward_scale``, or ``1 - gamma`` (returns of O(1) for rewards of O(1)) when unset,
        floored at 1e-3 so that ``gamma = 1`` does not scale every reward to 0."""
        return self.reward_scale if self.reward_scale is not None else max(1.0 - self.gamma, 1e-3)


@dataclass
class ModelConfig:
    hidden: int = 64  # width of every hidden layer (64 optimises 2.3x faster than 128)
    heads: int = 4  # attention heads
    # width of the neighbour attention in every observation encoder (a neighbour has 4 features);
    # None: hidden. Narrower makes a cooperative update cheaper (experiment=cooperative: 32)
    neighbour_hidden: Optional[int] = None
    # a prior policy to start from: the actor's initial logits per action (the env's action order),
    # its output layer's weights scaled by initial_output_scale so that every state starts near
    # softmax(prior); None: PyTorch's default initialisation (near uniform)
    initial_action_logits: Optional[list[float]] = None
    # with a prior: the factor on the output layer's initial weights. Small, every state starts at the
    # prior; but the layers below learn through these weights (after 204,800 steps at 0.01 a policy's
    # probabilities were the same in every state, at 1.0 a seed read its distance to the merge:
    # docs/results/general.md#trying-to-beat-the-always-merge-rule)
    initial_output_scale: float = 0.01

    def __post_init__(self) -> None:
        check(
            self.initial_action_logits is None or all(math.isfinite(float(v)) for v in self.initial_action_logits),
            "model.initial_action_logits",
            "must be null or a list of finite numbers",
            self.initial_action_logits,
        )
        check(
            isinstance(self.initial_output_scale, (int, float))
            and not isinstance(self.initial_output_scale, bool)
            and 0 < self.initial_output_scale <= 1,
            "model.initial_output_scale",
            "must be a number in (0, 1]",
            self.initial_output_scale,
        )
        integer("model.hidden", self.hidden)
        check(
            isinstance(self.heads, int) and self.heads > 0 and self.hidden % self.heads == 0,
            "model.heads",
            f"must be an integer > 0 dividing model.hidden={self.hidden}",
            self.heads,
        )
        check(
            self.neighbour_hidden is None
            or (
                isinstance(self.neighbour_hidden, int)
                and not isinstance(self.neighbour_hidden, bool)
                and self.neighbour_hidden > 0
                and self.neighbour_hidden % self.heads == 0
            ),
            "model.neighbour_hidden",
            f"must be null or an integer > 0 divisible by model.heads={self.heads}",
            self.neighbour_hidden,
        )
