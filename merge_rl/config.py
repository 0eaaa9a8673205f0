"""Typed configuration: one dataclass per component, registered in Hydra's ConfigStore.

Hydra type-checks overrides against these schemas (``env.max_agents=abc`` fails while composing);
the range checks in ``__post_init__`` run when :func:`to_config` turns the composed DictConfig into
dataclasses, i.e. once, before any SUMO or worker process starts. Every failure is a
:class:`ConfigError` whose one-line message names the field (``env.max_agents must be > 0, got -1``).

It imports only the project's leaves: its errors (:mod:`merge_rl.errors`), the bounds from the road
and the machine (:mod:`merge_rl.limits`), the road read from its network (:mod:`merge_rl.scenario.road`,
sumolib), the checks of user-supplied route files (:mod:`merge_rl.scenario.files`), the registered
observations (:mod:`merge_rl.observation_registry`) and action sets (:mod:`merge_rl.actions`, numpy);
nothing that imports torch, TorchRL or SUMO.
The registered rules are read when an evaluation config is validated.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import sys
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from merge_rl.actions import ACTION_SETS
from merge_rl.errors import ConfigError, TrainingError  # noqa: F401 - re-exported: merge_rl.config.ConfigError
from merge_rl.limits import check_collector, check_env, check_local_workers, check_training
from merge_rl.observation_registry import OBSERVATIONS
from merge_rl.scenario.drivers import DriversConfig
from merge_rl.scenario.files import ScenarioFileError, check_routes
from merge_rl.scenario.generate import GENERATED, generate_road
from merge_rl.scenario.network import PRESET_ROUTES, preset_network
from merge_rl.scenario.road import Road, RoadError, build_road

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


class Backend(str, Enum):
    libsumo = "libsumo"  # in-process, fast; one simulation per process
    traci = "traci"  # socket; needed for sumo-gui


class Control(str, Enum):
    rl = "rl"  # AVs: lane-change mode 512, lane changes only on the policy's request
    lc2013 = "lc2013"  # AVs' lane changes handed back to SUMO's LC2013 (baseline); cooperative ease-off still acts


class ActionSet(str, Enum):
    """The command line's names of the registered action sets (:data:`merge_rl.actions.ACTION_SETS`:
    the actions themselves); a set registered in code is usable from the command line with one line here."""

    merge = "merge"  # the paper's: keep lane / request a merge (only right-lane AVs have a choice)
    cooperative = "cooperative"  # lane intent x longitudinal intent (cruise / ease off): every AV acts


_unregistered = sorted({a.value for a in ActionSet} - set(ACTION_SETS))
if _unregistered:
    raise ImportError(f"merge_rl.config.ActionSet names action sets that merge_rl.actions lacks: {_unregistered}")


class CollectorBackend(str, Enum):
    local = "local"  # worker processes on this machine
    ray = "ray"  # Ray remote collectors


class WorkerFailure(str, Enum):
    stop = "stop"  # stop training with the last checkpoint
    restart = "restart"  # replace the collector (up to collector.max_restarts)


class LoggerBackend(str, Enum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"  # offline


class BestBy(str, Enum):
    """What ranks a run's checkpoints for ``best`` (``resolve_checkpoint``, ``evaluate``'s default)."""

    episode_reward = "episode_reward"  # the team return of training's latest finished episodes
    # the team return on logger.eval_seeds, scored at every checkpoint: the same traffic for every
    # checkpoint, where training's episodes differ in demand by more than policies do
    validation = "validation"


class CollisionAction(str, Enum):
    remove = "remove"
    warn = "warn"


def _check(ok: bool, name: str, msg: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"{name} {msg}, got {value!r}")


def _finite(name: str, value: float) -> None:
    _check(isinstance(value, (int, float)) and math.isfinite(value), name, "must be a finite number", value)


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    _check(value > 0, name, "must be > 0", value)


def _one_of(name: str, value: Any, options: type[Enum]) -> None:
    """A closed set of options: an Enum member or its value (dataclasses built in Python)."""
    allowed = [o.value for o in options]
    _check(getattr(value, "value", value) in allowed, name, f"must be one of {sorted(allowed)}", value)


def _fraction(name: str, value: float) -> None:
    _finite(name, value)
    _check(0.0 <= value <= 1.0, name, "must be in [0, 1]", value)


@dataclass
class RewardConfig:
    """Per-agent reward R_t = w_speed * R_s + w_merge * R_c (paper, Sec. II) - collision_penalty, plus
    the team terms of ``scenario=cooperative`` (0 by default): - w_delay * delay rate + w_discharge *
    vehicles discharged - emergency_brake_penalty * emergency brakes (:mod:`merge_rl.envs.reward`)."""

    w_speed: float = 1.0  # w1: weight of the mean normalised speed of ego + neighbours
    w_merge: float = 1.0  # w2: weight of R_c = -((x - d) / d)^2 for x <= d, 0 once merged
    merge_threshold_m: float = 100.0  # d: distance to the merge point where R_c starts [m]
    collision_penalty: float = 1.0  # subtracted once from an AV involved in a collision (not in the paper)
    w_delay: float = 0.0  # team: weight of the delay rate of every due vehicle (delay accrued / decision interval)
    w_discharge: float = 0.0  # team: weight of the vehicles that reached the end of the road in the step
    emergency_brake_penalty: float = 0.0  # team: per emergency brake (any vehicle) in the step
    # the weight of each registered reward term without a field of its own (merge_rl.envs.reward.register_term;
    # a term not named here weighs 0)
    weights: dict[str, float] = field(default_factory=dict)

    def validate(self, prefix: str = "env.reward") -> None:
        _finite(f"{prefix}.w_speed", self.w_speed)
        _finite(f"{prefix}.w_merge", self.w_merge)
        _positive(f"{prefix}.merge_threshold_m", self.merge_threshold_m)
        for name, w in self.weights.items():
            _finite(f"{prefix}.weights.{name}", w)
        for name in ("collision_penalty", "w_delay", "w_discharge", "emergency_brake_penalty"):
            _finite(f"{prefix}.{name}", getattr(self, name))
            _check(getattr(self, name) >= 0, f"{prefix}.{name}", "must be >= 0", getattr(self, name))


@dataclass
class RoadConfig:
    """The road (``road=<preset>``, ``conf/road/<name>.yaml``): a SUMO network and the routes through it.

    A preset's network is generated from the lengths below (:mod:`merge_rl.scenario.network`);
    ``net_file`` takes any ``.net.xml`` instead, with ``routes`` through it (default: the preset's).
    :mod:`merge_rl.scenario.road` reads the merge from the network itself.
    """

    preset: str = (
        "lane_drop"  # a generated road: lane_drop | lane_drop_3 | on_ramp | bottleneck | generated (unless net_file)
    )
    seed: Optional[int] = None  # preset=generated: the road drawn from this seed (merge_rl.scenario.generate)
    net_file: Optional[str] = None  # any SUMO .net.xml instead of the preset's network
    # edge ids from each entry to the exit (one exit); None: the preset's. Any: numeric ids (OpenStreetMap's way
    # ids) parse as numbers on the command line and are read back as strings
    routes: Optional[list[list[Any]]] = None
    route_shares: Optional[list[float]] = None  # share of the demand per route; None: by entry lanes
    # the demand per route [veh/h] (their sum replaces env.demand's level, which then only labels runs); None: off
    route_flows_vph: Optional[list[float]] = None
    zone_downstream_m: float = 0.0  # AVs remain agents this far past the last merge point [m]
    approach_length_m: float = 300.0  # preset: the section before the merge (lane_drop*: the ending lane's length) [m]
    downstream_length_m: float = 500.0  # preset: the section after the merge point [m]
    ramp_length_m: float = 200.0  # on_ramp: the ramp before it joins the motorway [m]
    accel_length_m: float = 200.0  # on_ramp: the acceleration lane, from the join to its end [m]
    middle_length_m: float = 280.0  # bottleneck: the two-lane section between its zipper junctions [m]
    speed_mps: Optional[float] = None  # preset: the lanes' speed limit [m/s]; None: env.speed_limit_mps

    def validate(self, speed_limit_mps: float, prefix: str = "road") -> Road:
        """Check the fields, build (or reuse) the :class:`Road`; a bad road is one :class:`ConfigError`."""
        presets = sorted([*PRESET_ROUTES, GENERATED])
        _check(self.preset in presets, f"{prefix}.preset", f"must be one of {presets}", self.preset)
        generated = None
        if self.preset == GENERATED and self.net_file is None:
            _check(
                isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"{prefix}.seed",
                "must be an integer >= 0 with preset=generated (the road's seed)",
                self.seed,
            )
            generated = generate_road(self.seed)
        for name in ("approach_length_m", "downstream_length_m", "ramp_length_m", "accel_length_m", "middle_length_m"):
            _positive(f"{prefix}.{name}", getattr(self, name))
        if self.speed_mps is not None:
            _positive(f"{prefix}.speed_mps", self.speed_mps)
        _finite(f"{prefix}.zone_downstream_m", self.zone_downstream_m)
        _check(self.zone_downstream_m >= 0, f"{prefix}.zone_downstream_m", "must be >= 0", self.zone_downstream_m)
        if self.net_file is not None:
            _check(
                isinstance(self.net_file, str) and self.net_file.strip() != "",
                f"{prefix}.net_file",
                "must be a path or null",
                self.net_file,
            )
            self.net_file = str(Path(self.net_file).expanduser().absolute())  # workers may start elsewhere
            net = self.net_file
        elif generated is not None:
            net = generated.net_file
        else:
            net = str(
                preset_network(
                    self.preset,
                    self.approach_length_m,
                    self.downstream_length_m,
                    speed_limit_mps if self.speed_mps is None else self.speed_mps,
                    self.ramp_length_m,
                    self.accel_length_m,
                    self.middle_length_m,
                )
            )
        if self.routes is not None:
            _check(
                isinstance(self.routes, list) and all(isinstance(r, list) for r in self.routes),
                f"{prefix}.routes",
                "must be a list of routes, each a list of edge ids",
                self.routes,
            )
            self.routes = [[str(e) for e in r] for r in self.routes]
        if self.routes is not None:
            routes = self.routes
        elif generated is not None:
            routes = [list(r) for r in generated.routes]
        else:
            routes = PRESET_ROUTES[self.preset]
        shares = self.route_shares
        if self.route_flows_vph is not None:
            flows, name = self.route_flows_vph, f"{prefix}.route_flows_vph"
            _check(self.route_shares is None, name, f"replaces {prefix}.route_shares: give one of them", flows)
            _check(len(flows) == len(routes), name, f"must give one flow per route ({len(routes)})", flows)
            for f in flows:
                _finite(name, f)
            _check(all(f >= 0 for f in flows) and sum(flows) > 0, name, "must be >= 0 with a positive sum", flows)
            shares = flows
        try:
            return _cached_road(
                net,
                _mtime(net),
                tuple(tuple(r) for r in routes),
                None if shares is None else tuple(shares),
                float(self.zone_downstream_m),
            )
        except RoadError as e:
            msg = str(e)
            if msg.startswith("road."):
                raise ConfigError(msg.replace("road.", f"{prefix}.", 1)) from None
            where = f"{prefix}.net_file={net!r}" if self.net_file else f"{prefix}.preset={self.preset!r} ({net})"
            raise ConfigError(f"{where} {msg}") from None


_DEFAULT_ROAD = RoadConfig()


def _mtime(path: str) -> float:
    try:
        return Path(path).stat().st_mtime
    except OSError:
        return -1.0


@functools.lru_cache(maxsize=32)
def _cached_road(net: str, mtime: float, routes, shares, zone_downstream_m: float) -> Road:
    road = build_road(net, routes, shares, zone_downstream_m)
    if road.unreached:  # once per road and process (cached): worth knowing, not an error
        lanes = ", ".join(repr(x) for x in road.unreached)
        print(
            f"merge_rl: info: lanes {lanes} of the route edges are reached by no route: not the road's", file=sys.stderr
        )
    return road


@dataclass
class EnvConfig:
    """The merge scenario and its TorchRL environment (:mod:`merge_rl.envs.merge_env`) on its road (``road``)."""

    backend: Backend = Backend.libsumo
    control: Control = Control.rl
    # a registered action set (merge_rl.actions.ACTION_SETS): merge, the paper's binary action (with the local
    # observation); cooperative: (keep | merge) x (cruise | ease off), with the leader/follower observation
    actions: ActionSet = ActionSet.merge
    # a registered observation (merge_rl.observation_registry.OBSERVATIONS): local, the paper's K nearest within
    # range; leader_follower, the leader and follower in the own and the adjacent lane (scenario=cooperative)
    observation: str = "local"
    ease_off_decel_mps2: float = 1.0  # cooperative "ease off": the AV slows down at this rate over the decision
    # no speed command (ease off) on an AV within this many seconds of travel (and 10 m) of a junction whose link
    # has foes, nor inside it: SUMO's junction model times its foes by the AV's own driving (docs/scenario.md);
    # 0: no guard
    junction_guard_s: float = 3.0
    max_agents: int = 16  # padded agent slots
    max_neighbours: int = 6  # padded neighbour set per agent
    neighbour_range_m: float = 8.0  # longitudinal range of the local observation [m] (paper: 8 m)
    # > 0: every AV's ego observation gets a 4th feature, the mean speed / speed limit of the vehicles
    # in the last merge_broadcast_m of the approach and the first 50 m downstream (1 when none): the
    # merge area's state broadcast to all AVs (V2I), which an AV far upstream cannot see. 0: off
    merge_broadcast_m: float = 0.0
    step_length_s: float = 0.25  # SUMO step [s]
    action_interval_s: float = (
        1.5  # decision period [s]; a multiple of step_length_s (6 SUMO steps: docs/throughput.md)
    )
    episode_s: float = 300.0  # episode horizon in simulated seconds (truncation)
    speed_limit_mps: float = 25.0  # road speed limit; also the speed normaliser [m/s]
    demand: str = "medium"  # a key of demand_levels_vph
    demand_levels_vph: dict[str, float] = field(
        default_factory=lambda: {"low": 1000.0, "medium": 1800.0, "high": 2500.0}
    )  # total inflow over both lanes [veh/h]
    # share of a route's inflow entering on its lanes that must merge (the ending lane): the route files'
    # DemandSpec.merging_lane_share (one quantity; the field keeps its first name for stored configs)
    right_lane_share: float = 0.5
    av_share: float = 0.3  # probability that a spawned vehicle is an AV
    # share of AVs held: a merge request is legal only within U(0, d) of the merge point (training's
    # exploring starts, set from collector.merge_hold_share; 0 = the paper's task, as evaluated)
    merge_hold_share: float = 0.0
    flow_episode_jitter: float = 0.2  # per-episode flow factor ~ U(1 - a, 1 + a)
    flow_segment_jitter: float = 0.3  # within-episode factor ~ U(1 - b, 1 + b), per segment
    flow_segment_s: float = 60.0  # length of a constant-rate demand segment [s]
    time_to_teleport_s: float = 120.0  # SUMO's --time-to-teleport (<= 0 disables)
    stuck_speed_mps: float = 0.5  # a right-lane vehicle slower than this ...
    stuck_distance_m: float = 10.0  # ... within this distance of the lane end is stuck
    emergency_decel_mps2: float = 4.5  # braking harder than this counts as an emergency brake [m/s^2]
    collision_action: CollisionAction = CollisionAction.remove
    sumo_extra_args: list[str] = field(default_factory=list)  # appended to the SUMO command line
    route_file: Optional[str] = None  # a route file for every episode instead of the generated demand (AV ids 'av.*')
    reward: RewardConfig = field(default_factory=RewardConfig)
    # the road: the top-level `road` group (conf/config.yaml sets env.road: ${road}); None: road=lane_drop
    road: Any = None
    # the human drivers: the top-level `drivers` group (env.drivers: ${drivers}); None: drivers=krauss
    drivers: Any = None

    def __post_init__(self) -> None:
        if self.road is None or isinstance(self.road, RoadConfig):
            pass  # None: road=lane_drop (left None so that the schema's env.road stays untyped: ${road})
        elif isinstance(self.road, dict):
            self.road = RoadConfig(**self.road)
        elif not isinstance(self.road, RoadConfig):
            self.road = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RoadConfig), self.road))
        if isinstance(self.drivers, dict):  # None: drivers=krauss; a DriversConfig validates itself
            self.drivers = DriversConfig(**self.drivers)
        elif self.drivers is not None and not isinstance(self.drivers, DriversConfig):
            self.drivers = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DriversConfig), self.drivers))
        self.validate()

    @property
    def road_model(self) -> Road:
        """The :class:`~merge_rl.scenario.road.Road` of ``road`` (built once per network and routes)."""
        return (self.road or _DEFAULT_ROAD).validate(self.speed_limit_mps)

    @property
    def drivers_config(self) -> DriversConfig:
        """The human drivers of ``drivers`` (None: ``drivers=krauss``, SUMO's Krauss defaults)."""
        return self.drivers or DriversConfig()

    @property
    def flow_vph(self) -> float:
        """The total inflow [veh/h]: ``road.route_flows_vph`` summed where given, else the demand level's."""
        flows = (self.road or _DEFAULT_ROAD).route_flows_vph
        return float(sum(flows)) if flows else float(self.demand_levels_vph[self.demand])

    @property
    def steps_per_action(self) -> int:
        return int(round(self.action_interval_s / self.step_length_s))

    def validate(self, prefix: str = "env") -> None:
        _check(
            isinstance(self.max_agents, int) and self.max_agents > 0,
            f"{prefix}.max_agents",
            "must be an integer > 0",
            self.max_agents,
        )
        _check(
            isinstance(self.max_neighbours, int) and self.max_neighbours > 0,
            f"{prefix}.max_neighbours",
            "must be an integer > 0",
            self.max_neighbours,
        )
        for name in (
            "neighbour_range_m",
            "step_length_s",
            "action_interval_s",
            "episode_s",
            "speed_limit_mps",
            "flow_segment_s",
            "stuck_speed_mps",
            "stuck_distance_m",
            "emergency_decel_mps2",
            "ease_off_decel_mps2",
        ):
            _positive(f"{prefix}.{name}", getattr(self, name))
        _finite(f"{prefix}.junction_guard_s", self.junction_guard_s)
        _check(self.junction_guard_s >= 0, f"{prefix}.junction_guard_s", "must be >= 0 s", self.junction_guard_s)
        ratio = self.action_interval_s / self.step_length_s
        _check(
            abs(ratio - round(ratio)) < 1e-6,
            f"{prefix}.action_interval_s",
            f"must be a multiple of step_length_s={self.step_length_s}",
            self.action_interval_s,
        )
        _check(
            self.demand in self.demand_levels_vph,
            f"{prefix}.demand",
            f"must be one of {sorted(self.demand_levels_vph)}",
            self.demand,
        )
        for level, vph in self.demand_levels_vph.items():
            _finite(f"{prefix}.demand_levels_vph.{level}", vph)
            _check(vph >= 0, f"{prefix}.demand_levels_vph.{level}", "must be >= 0 veh/h", vph)
        for name in ("right_lane_share", "av_share", "flow_episode_jitter", "flow_segment_jitter", "merge_hold_share"):
            _fraction(f"{prefix}.{name}", getattr(self, name))
        _finite(f"{prefix}.time_to_teleport_s", self.time_to_teleport_s)
        _finite(f"{prefix}.merge_broadcast_m", self.merge_broadcast_m)
        _positive(f"{prefix}.speed_limit_mps", self.speed_limit_mps)
        road = self.road_model
        L = road.approach_length_m
        _check(
            0 <= self.merge_broadcast_m <= L,
            f"{prefix}.merge_broadcast_m",
            f"must be 0 (off) or a length within the approach (0, {L:g}] m",
            self.merge_broadcast_m,
        )
        _check(
            getattr(self.actions, "value", self.actions) in ACTION_SETS,
            f"{prefix}.actions",
            f"must be one of {sorted(ACTION_SETS)} (registered action sets)",
            self.actions,
        )
        _check(
            self.observation in OBSERVATIONS,
            f"{prefix}.observation",
            f"must be one of {sorted(OBSERVATIONS)} (registered observations)",
            self.observation,
        )
        need = OBSERVATIONS[self.observation]
        _check(
            self.max_neighbours >= need.min_neighbours,
            f"{prefix}.max_neighbours",
            f"must be >= {need.min_neighbours} with {prefix}.observation={self.observation} ({need.needs})",
            self.max_neighbours,
        )
        self.reward.validate(f"{prefix}.reward")
        check_env(self, road, prefix)  # upper bounds from the road and the machine
        if self.route_file is not None:
            self._check_route_file(road, prefix)

    def _check_route_file(self, road: Road, prefix: str) -> None:
        """A user's route file: an absolute path (worker processes may start elsewhere), checked now."""
        path = self.route_file
        _check(isinstance(path, str) and path.strip() != "", f"{prefix}.route_file", "must be a path or null", path)
        path = str(Path(path).expanduser().absolute())
        try:
            check_routes(path, {lane.edge for lane in road.lanes.values() if lane.kind != "internal"})
        except ScenarioFileError as e:
            raise ConfigError(f"{prefix}.route_file={path!r} {e}") from None
        self.route_file = path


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


class CheckpointChoice(str, Enum):
    chosen = "chosen"  # the latest, unless an earlier one is better by a paired interval (training.checkpoints)
    best = "best"  # the highest score of logger.best_by
    latest = "latest"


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
            _positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("gamma", "lmbda"):
            _fraction(f"{prefix}.{name}", getattr(self, name))
        for name in ("epochs", "minibatch_size", "max_faulty_iterations"):
            _check(
                isinstance(getattr(self, name), int) and getattr(self, name) > 0,
                f"{prefix}.{name}",
                "must be an integer > 0",
                getattr(self, name),
            )
        for name in ("entropy_coeff", "critic_coeff"):
            _finite(f"{prefix}.{name}", getattr(self, name))
        _check(
            isinstance(self.name, str) and self.name != "",
            f"{prefix}.name",
            "must name a registered algorithm",
            self.name,
        )
        own = type(self).__dataclass_fields__["name"].default
        if type(self) is not AlgoConfig:  # an algorithm's own config (registered subclass)
            _check(
                self.name == own,
                f"{prefix}.name",
                f"must be {own!r}, the algorithm of this config (choose an algorithm with algo=<name>, conf/algo/)",
                self.name,
            )
        _one_of(f"{prefix}.group_reward", self.group_reward, GroupReward)
        _one_of(f"{prefix}.critic_loss", self.critic_loss, CriticLoss)
        _check(isinstance(self.value_norm, bool), f"{prefix}.value_norm", "must be true or false", self.value_norm)
        if self.clip_value is not None:
            _positive(f"{prefix}.clip_value", self.clip_value)
        _one_of(f"{prefix}.lr_schedule", self.lr_schedule, LRSchedule)
        if self.reward_scale is not None:
            _positive(f"{prefix}.reward_scale", self.reward_scale)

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
    # its output layer's weights scaled by 0.01 so that every state starts near softmax(prior);
    # None: PyTorch's default initialisation (near uniform)
    initial_action_logits: Optional[list[float]] = None

    def __post_init__(self) -> None:
        _check(
            self.initial_action_logits is None or all(math.isfinite(float(v)) for v in self.initial_action_logits),
            "model.initial_action_logits",
            "must be null or a list of finite numbers",
            self.initial_action_logits,
        )
        _check(isinstance(self.hidden, int) and self.hidden > 0, "model.hidden", "must be an integer > 0", self.hidden)
        _check(
            isinstance(self.heads, int) and self.heads > 0 and self.hidden % self.heads == 0,
            "model.heads",
            f"must be an integer > 0 dividing model.hidden={self.hidden}",
            self.heads,
        )
        _check(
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


@dataclass
class CollectorConfig:
    """Where the SUMO simulations run (``conf/collector/{local,ray}.yaml``; one simulation per process).

    ``local``: ``workers`` processes on this machine (TorchRL's ``MultiSyncCollector``; 1 collects in
    the main process). ``ray``: ``workers`` remote collectors of TorchRL's ``RayCollector``, each
    holding one SUMO, on a Ray cluster started here (``ray_num_cpus``) or joined (``address``).
    A worker that dies stops training with the last checkpoint (``on_worker_failure=stop``) or is
    replaced by a fresh collector up to ``max_restarts`` times (``restart``).
    """

    backend: CollectorBackend = CollectorBackend.local
    workers: int = 2  # SUMO processes: local worker processes, or Ray remote collectors
    frames_per_batch: int = 2048  # env steps per iteration, over all workers
    # env steps of the whole run: the default scenario's main command (`make train`) is decisive within it
    # on 3 of 3 seeds (P(merge) >= 0.9 on held-out keep-lane probes; docs/throughput.md#time-to-quality)
    total_frames: int = 61_440
    on_worker_failure: WorkerFailure = WorkerFailure.stop
    max_restarts: int = 3  # restarts allowed over the whole run with on_worker_failure=restart
    cpus_per_worker: float = 1.0  # ray: CPUs reserved per remote collector
    ray_num_cpus: Optional[int] = None  # ray: CPUs of the local cluster started here (None: all)
    address: Optional[str] = None  # ray: join an existing cluster ("auto", "ray://head:10001"); None: start one
    # env.merge_hold_share of the training envs only: half the AVs reach the lane end unmerged, so the
    # decisions that matter most (within d of the merge point) are sampled although a policy that
    # merges early never drives there itself; evaluation always runs the paper's task (no holds)
    merge_hold_share: float = 0.5

    def __post_init__(self) -> None:
        _one_of("collector.backend", self.backend, CollectorBackend)
        _one_of("collector.on_worker_failure", self.on_worker_failure, WorkerFailure)
        for name in ("workers", "frames_per_batch", "total_frames"):
            v = getattr(self, name)
            _check(isinstance(v, int) and v > 0, f"collector.{name}", "must be an integer > 0", v)
        _check(
            isinstance(self.max_restarts, int) and self.max_restarts >= 0,
            "collector.max_restarts",
            "must be an integer >= 0",
            self.max_restarts,
        )
        _positive("collector.cpus_per_worker", self.cpus_per_worker)
        _fraction("collector.merge_hold_share", self.merge_hold_share)
        _check(
            self.ray_num_cpus is None or (isinstance(self.ray_num_cpus, int) and self.ray_num_cpus > 0),
            "collector.ray_num_cpus",
            "must be null or an integer > 0",
            self.ray_num_cpus,
        )
        if self.backend == "ray":
            _check(
                self.frames_per_batch % self.workers == 0,
                "collector.frames_per_batch",
                f"must be a multiple of collector.workers={self.workers} with collector=ray",
                self.frames_per_batch,
            )
            _check(
                self.address is not None
                or self.ray_num_cpus is None
                or self.ray_num_cpus >= self.workers * self.cpus_per_worker,
                "collector.ray_num_cpus",
                f"must be >= collector.workers x collector.cpus_per_worker = {self.workers * self.cpus_per_worker:g}",
                self.ray_num_cpus,
            )
            if importlib.util.find_spec("ray") is None:
                raise ConfigError('collector=ray needs Ray, which is not installed: pip install -e ".[distributed]"')
        check_collector(self)  # CPUs (Ray) and memory (worker processes) of this machine


@dataclass
class LoggerConfig:
    backend: LoggerBackend = LoggerBackend.csv
    checkpoint_every: int = 5  # iterations between checkpoints
    keep_checkpoints: int = 3
    eval_every: int = 10  # iterations between greedy evaluations on eval_seeds (0 = never)
    eval_seeds: list[int] = field(default_factory=lambda: [900, 901])  # held out from training
    best_by: BestBy = BestBy.episode_reward  # validation: checkpoints ranked on eval_seeds (see BestBy)
    # a keep_lane drive on each seed (held out from training) gives the fixed probe of queue states whose
    # P(merge) is logged after every update (merge_rl/training/probe.py; merge action set only; [] = none)
    probe_seeds: list[int] = field(default_factory=lambda: [910])

    def __post_init__(self) -> None:
        _one_of("logger.backend", self.backend, LoggerBackend)
        _one_of("logger.best_by", self.best_by, BestBy)
        _check(
            self.best_by != BestBy.validation or len(self.eval_seeds) > 0,
            "logger.eval_seeds",
            "must name at least one seed with logger.best_by=validation",
            self.eval_seeds,
        )
        # TensorBoard is a default dependency and W&B the [wandb] extra: say so before any SUMO starts
        package, install = {
            "tensorboard": ("tensorboard", "pip install tensorboard"),
            "wandb": ("wandb", 'pip install -e ".[wandb]"'),
        }.get(LoggerBackend(self.backend).value, (None, None))
        if package is not None and importlib.util.find_spec(package) is None:
            raise ConfigError(f"logger.backend={package} needs {package}, which is not installed: {install}")
        for name in ("checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name)
            _check(isinstance(v, int) and v > 0, f"logger.{name}", "must be an integer > 0", v)
        _check(
            isinstance(self.eval_every, int) and self.eval_every >= 0,
            "logger.eval_every",
            "must be an integer >= 0",
            self.eval_every,
        )


@dataclass
class Config:
    """Top-level config of the apps (``python -m merge_rl.train``)."""

    seed: int = 0
    # the road group (road=lane_drop | lane_drop_3 | on_ramp | bottleneck, road.net_file=..., road.routes=...): the env's
    # road (env.road); None: env.road as given
    road: Optional[RoadConfig] = None
    # the drivers group (drivers=krauss | krauss_calibrated, drivers.params.accel=...): the env's human
    # drivers (env.drivers); None: env.drivers as given
    drivers: Optional[DriversConfig] = None
    env: EnvConfig = field(default_factory=EnvConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    run_dir: Optional[str] = None  # defaults to Hydra's run directory
    resume: Optional[str] = None  # run dir or checkpoint to continue from
    # torch intra-op threads while optimising; None: the CPUs this process may run on (at most
    # torch's own default: OMP_NUM_THREADS, which Ray sets per job) that no other process is running
    # on when the update starts (merge_rl.training.update.idle_cpus). The collector's workers wait while
    # the learner optimises, so their cores are free then (measured: the cooperative update 1.4x
    # faster with 2 threads than 1 on 2 cores; a thread on a CPU another process holds makes it
    # 13-18x slower). The float rounding of the update depends on it: 1 gives the same numbers on any machine
    learner_threads: Optional[int] = None

    def __post_init__(self) -> None:
        sync_env_groups(self)
        _check(
            self.learner_threads is None or (isinstance(self.learner_threads, int) and self.learner_threads > 0),
            "learner_threads",
            "must be null or an integer > 0",
            self.learner_threads,
        )
        check_training(self)  # batch vs minibatch vs run, and their memory on this machine


def sync_env_groups(cfg) -> None:
    """The top-level ``road`` and ``drivers`` groups are the env's road and human drivers: one object
    each, validated with the env (a command-line override may have changed either copy)."""
    for name in ("road", "drivers"):
        ours = getattr(cfg, name)
        if ours is None:  # only the env's copy is set: the top level takes it
            setattr(cfg, name, getattr(cfg.env, name))
        else:  # the top-level group wins (equal or changed by an override), one object for both
            setattr(cfg.env, name, ours)
        cfg.env.validate()


def register_configs() -> None:
    """Register the schemas so that yaml files can start from them (``defaults: [schema, ...]``)."""
    cs = ConfigStore.instance()
    cs.store(name="schema", node=Config)


register_configs()


def to_config(cfg: DictConfig | Config) -> Config:
    """Composed DictConfig -> validated :class:`Config` dataclasses (raises :class:`ConfigError`)."""
    if isinstance(cfg, Config):
        return cfg
    return OmegaConf.to_object(cfg)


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
    "merge": Path(__file__).resolve().parents[1] / "pretrained" / "poca",
    "cooperative": Path(__file__).resolve().parents[1] / "pretrained" / "cooperative",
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


@dataclass
class RuleConfig:
    """Parameters of the rule baselines (:mod:`merge_rl.policies.rules`), tuned by a sweep (docs/results/cooperative.md)."""

    zipper_m: float = 100.0  # zipper: right-lane AVs request the merge only within this distance of the merge point
    gap_headway_s: float = 1.0  # gap_acceptance: lead and lag time headway in the target lane above this
    courtesy_gap_m: float = 10.0  # courtesy: ease off for a right-lane vehicle at most this far ahead (bumper gap)
    courtesy_distance_m: float = 150.0  # courtesy: ... while within this distance of the merge point

    def __post_init__(self) -> None:
        for name in ("zipper_m", "gap_headway_s", "courtesy_gap_m", "courtesy_distance_m"):
            _positive(f"rules.{name}", getattr(self, name))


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
        _one_of("which", self.which, CheckpointChoice)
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
        _check(len(self.policies) > 0, "policies", "must name at least one policy", self.policies)
        names, rules, actions = policy_names(), _rules(), ActionSet(self.env.actions).value
        for p in self.policies:
            _check(p in names, "policies", f"must be a subset of {list(names)}", p)
            if p in rules and actions not in rules[p].action_sets:
                _check(
                    False,
                    "policies",
                    f"names a rule that needs env.actions={'|'.join(rules[p].action_sets)} (scenario=cooperative)",
                    p,
                )
        _check(len(set(self.policies)) == len(self.policies), "policies", "must not repeat a name", self.policies)
        _check(
            len(self.seeds) > 0 and all(isinstance(s, int) for s in self.seeds),
            "seeds",
            "must be a non-empty list of integers",
            self.seeds,
        )
        _check(len(set(self.seeds)) == len(self.seeds), "seeds", "must not repeat a seed", self.seeds)
        _check(len(self.demand) > 0, "demand", "must name at least one level", self.demand)
        for d in self.demand:
            _check(
                d in self.env.demand_levels_vph,
                "demand",
                f"must be a subset of {sorted(self.env.demand_levels_vph)}",
                d,
            )
        _check(len(set(self.demand)) == len(self.demand), "demand", "must not repeat a level", self.demand)
        for name in ("episodes", "workers"):
            v = getattr(self, name)
            _check(isinstance(v, int) and v > 0, name, "must be an integer > 0", v)
        check_local_workers("workers", self.workers)
        _positive("speed", self.speed)
        _check(
            self.gif is None or str(self.gif).endswith(".gif"), "gif", "must be a path ending in .gif or null", self.gif
        )
        _check(
            self.timespace_policy is None or self.timespace_policy in self.policies,
            "timespace_policy",
            f"must be one of policies={list(self.policies)}",
            self.timespace_policy,
        )
        _check(
            self.timespace_compare is None or self.timespace_compare in self.policies,
            "timespace_compare",
            f"must be one of policies={list(self.policies)}",
            self.timespace_compare,
        )
        _check(
            self.timespace_demand is None or self.timespace_demand in self.demand,
            "timespace_demand",
            f"must be one of demand={list(self.demand)}",
            self.timespace_demand,
        )
        _check(
            self.timespace_seed is None or self.timespace_seed in self.seeds,
            "timespace_seed",
            f"must be one of seeds={list(self.seeds)}",
            self.timespace_seed,
        )


ConfigStore.instance().store(name="evaluate_schema", node=EvalConfig)
