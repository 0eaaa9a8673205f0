"""The evaluation's config (:class:`EvalConfig`, ``conf/evaluate.yaml``), the rules' parameters
(:class:`RuleConfig`) and the policy defaults: which policies a scenario scores and the shipped
checkpoint per action set (:data:`PRETRAINED`). The registered rules are read when an evaluation
config is validated."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Optional

from merge_rl.config.checks import check, integer, one_of, positive
from merge_rl.config.env import ActionSet, EnvConfig, RoadConfig, sync_env_groups
from merge_rl.limits import check_local_workers
from merge_rl.scenario.drivers import DriversConfig

# the checkpoint's actor, greedy (argmax) or sampling from its distribution (seeded by the job's seed)
TRAINED_POLICIES = ("trained", "trained_sampled")


def _rules() -> dict:
    """The registered rules (:mod:`merge_rl.policies.registry`; importing the rules registers the built-in ones)."""
    from merge_rl.policies import rules  # noqa: F401 - torch is imported only when an evaluation config is read

    return rules.RULES


def policy_names() -> tuple[str, ...]:
    """Every policy the evaluation knows: the trained ones, then the registered rules in order."""
    return (*TRAINED_POLICIES, *_rules())


#: The shipped policy per action set: what `trained` scores when no checkpoint is given.
PRETRAINED = {
    "merge": Path(__file__).resolve().parents[2] / "pretrained" / "poca",
    "cooperative": Path(__file__).resolve().parents[2] / "pretrained" / "cooperative",
}


def default_checkpoint(env: "EnvConfig") -> Path:
    """The shipped policy of ``env``'s action set (:data:`PRETRAINED`)."""
    return PRETRAINED[ActionSet(env.actions).value]


def default_policies(env: "EnvConfig") -> list[str]:
    """Every policy of :func:`policy_names` that ``env``'s action set supports; ``trained_sampled`` only
    with ``env.actions=cooperative``, where a decision is taken every 1.5 s and its argmax is not the
    policy's behaviour (a merge drawn with p = 0.25 per decision happens within seconds; the argmax
    never merges)."""
    actions, rules = ActionSet(env.actions).value, _rules()
    trained = list(TRAINED_POLICIES) if actions == ActionSet.cooperative.value else ["trained"]
    return trained + [name for name, r in rules.items() if actions in r.action_sets]


class CheckpointChoice(str, Enum):
    chosen = "chosen"  # the latest, unless an earlier one is better by a paired interval (training.checkpoints)
    best = "best"  # the highest score of logger.best_by
    latest = "latest"


@dataclass
class RuleConfig:
    """Parameters of the rule baselines (:mod:`merge_rl.policies.rules`), tuned by a sweep (docs/results/cooperative.md)."""

    zipper_m: float = 100.0  # zipper: right-lane AVs request the merge only within this distance of the merge point
    gap_headway_s: float = 1.0  # gap_acceptance: lead and lag time headway in the target lane above this
    courtesy_gap_m: float = 10.0  # courtesy: ease off for a right-lane vehicle at most this far ahead (bumper gap)
    courtesy_distance_m: float = 150.0  # courtesy: ... while within this distance of the merge point

    def __post_init__(self) -> None:
        for name in ("zipper_m", "gap_headway_s", "courtesy_gap_m", "courtesy_distance_m"):
            positive(f"rules.{name}", getattr(self, name))


@dataclass
class EvalConfig:
    """``python -m merge_rl.evaluate`` / ``merge_rl.replay`` (``conf/evaluate.yaml``).

    Every policy is scored on the same ``seeds`` x ``demand`` levels through the same env and
    metrics code; ``env`` is the scenario (``trained`` keeps its checkpoint's observation, control
    and reward fields: see :mod:`merge_rl.evaluate`).
    """

    road: Optional[RoadConfig] = None  # the road group, the env's road (see Config.road)
    drivers: Optional[DriversConfig] = None  # the drivers group, the env's human drivers (see Config.drivers)
    env: EnvConfig = field(default_factory=EnvConfig)
    # names from policy_names(), in table order; None = every policy the scenario's action set supports
    policies: Optional[list[str]] = None
    rules: RuleConfig = field(default_factory=RuleConfig)
    # for `trained`: checkpoint file or run folder; None = <repo>/pretrained/poca (pretrained/cooperative
    # with env.actions=cooperative)
    checkpoint: Optional[str] = None
    # which checkpoint of a run folder: chosen (the latest unless an earlier one is better by a paired
    # interval on the validation seeds; one line says which and why), best (by logger.best_by) or latest
    which: CheckpointChoice = CheckpointChoice.chosen
    seeds: list[int] = field(default_factory=lambda: list(range(1000, 1010)))  # held out (training uses small seeds)
    demand: list[str] = field(default_factory=lambda: ["low", "medium", "high"])  # keys of env.demand_levels_vph
    episodes: int = 1  # episodes per (policy, demand, seed); env.set_seed(seed) once, then consecutive episodes
    workers: int = 1  # processes for (policy, demand, seed) jobs (one libsumo each); 1 = in this process
    out_dir: Optional[str] = None  # None = Hydra's run dir (outputs/evaluate/<time>) or, from Python, a new one there
    timespace_policy: Optional[str] = None  # policy of the time-space diagram; None = the first of `policies`
    timespace_demand: Optional[str] = None  # its demand; None = the last of `demand` (the busiest by default)
    timespace_seed: Optional[int] = None  # its seed; None = the first of `seeds`
    # a second policy drawn on the same demand and seed, next to it (timespace_<policy>.png), e.g. the
    # best rule next to `trained`; None: one diagram
    timespace_compare: Optional[str] = None
    speed: float = 1.0  # replay: simulated seconds per wall-clock second in sumo-gui (1 = real time)
    gif: Optional[str] = None  # replay: write this GIF of one episode per policy instead (headless, no sumo-gui)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        sync_env_groups(self)
        one_of("which", self.which, CheckpointChoice)
        if self.policies is None:
            self.policies = default_policies(self.env)
            shipped = default_checkpoint(self.env)
            if self.checkpoint is None and not shipped.exists():  # rules only, rather than an error
                self.policies = [p for p in self.policies if p not in TRAINED_POLICIES]
                print(
                    f"note: no shipped policy at {shipped} yet: scoring the rules only (pass checkpoint=PATH "
                    "to score a trained one)",
                    file=sys.stderr,
                )
        check(len(self.policies) > 0, "policies", "must name at least one policy", self.policies)
        names, rules, actions = policy_names(), _rules(), ActionSet(self.env.actions).value
        for p in self.policies:
            check(p in names, "policies", f"must be a subset of {list(names)}", p)
            if p in rules and actions not in rules[p].action_sets:
                check(
                    False,
                    "policies",
                    f"names a rule that needs env.actions={'|'.join(rules[p].action_sets)} (scenario=cooperative)",
                    p,
                )
        check(len(set(self.policies)) == len(self.policies), "policies", "must not repeat a name", self.policies)
        check(
            len(self.seeds) > 0 and all(isinstance(s, int) for s in self.seeds),
            "seeds",
            "must be a non-empty list of integers",
            self.seeds,
        )
        check(len(set(self.seeds)) == len(self.seeds), "seeds", "must not repeat a seed", self.seeds)
        check(len(self.demand) > 0, "demand", "must name at least one level", self.demand)
        for d in self.demand:
            check(
                d in self.env.demand_levels_vph,
                "demand",
                f"must be a subset of {sorted(self.env.demand_levels_vph)}",
                d,
            )
        check(len(set(self.demand)) == len(self.demand), "demand", "must not repeat a level", self.demand)
        for name in ("episodes", "workers"):
            integer(name, getattr(self, name))
        check_local_workers("workers", self.workers)
        positive("speed", self.speed)
        check(
            self.gif is None or str(self.gif).endswith(".gif"), "gif", "must be a path ending in .gif or null", self.gif
        )
        for name, among in (
            ("timespace_policy", "policies"),
            ("timespace_compare", "policies"),
            ("timespace_demand", "demand"),
            ("timespace_seed", "seeds"),
        ):
            value, options = getattr(self, name), getattr(self, among)
            check(value is None or value in options, name, f"must be one of {among}={list(options)}", value)
