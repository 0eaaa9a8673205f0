"""The scenario's configs: the env (:class:`EnvConfig`), its reward (:class:`RewardConfig`) and its
road (:class:`RoadConfig`, built by :mod:`merge_rl.config.road_check`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Optional

from omegaconf import OmegaConf

from merge_rl.actions import ACTION_SETS
from merge_rl.config.checks import check, finite, fraction, integer, positive
from merge_rl.config.road_check import road_of
from merge_rl.errors import ConfigError
from merge_rl.limits import check_env
from merge_rl.observation_registry import OBSERVATIONS
from merge_rl.scenario.drivers import DriversConfig
from merge_rl.scenario.files import ScenarioFileError, check_routes
from merge_rl.scenario.road import Road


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
    cooperative_hold = "cooperative_hold"  # cooperative and a hold: the merge illegal for env.hold_action_m


_unregistered = sorted({a.value for a in ActionSet} - set(ACTION_SETS))
if _unregistered:
    raise ImportError(f"merge_rl.config.ActionSet names action sets that merge_rl.actions lacks: {_unregistered}")


class AvLaneChanges(str, Enum):
    """Which lane changes an AV under ``env.control=rl`` leaves to SUMO (docs/scenario.md)."""

    policy = "policy"  # none: lane-change mode 512 (the paper's), SUMO changes only on the policy's request
    # on lanes that need not merge, SUMO's strategic, cooperative, speed-gain and keep-right changes (mode 597:
    # what LC2013's drivers do beside a merge), and the move over is SUMO's, not an action; on a merging lane
    # every change stays the policy's (512)
    sumo_off_merging = "sumo_off_merging"
    # as sumo_off_merging off merging lanes; on a merging lane the policy decides whether the AV may merge and SUMO
    # how: a merge action turns SUMO's own changes on for the decision (mode 597: its strategic merge, which picks
    # the gap, adapts the AV's speed to it and asks the blocking followers to make room), any other action holds
    # the AV in its lane (512). The merge request of the other two is a TraCI change, none of which it does.
    sumo_merges = "sumo_merges"


class CollisionAction(str, Enum):
    remove = "remove"
    warn = "warn"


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
        finite(f"{prefix}.w_speed", self.w_speed)
        finite(f"{prefix}.w_merge", self.w_merge)
        positive(f"{prefix}.merge_threshold_m", self.merge_threshold_m)
        for name, w in self.weights.items():
            finite(f"{prefix}.weights.{name}", w)
        for name in ("collision_penalty", "w_delay", "w_discharge", "emergency_brake_penalty"):
            finite(f"{prefix}.{name}", getattr(self, name))
            check(getattr(self, name) >= 0, f"{prefix}.{name}", "must be >= 0", getattr(self, name))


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
        """Check the fields, build (or reuse) the :class:`Road` (:func:`merge_rl.config.road_check.road_of`:
        netconvert for a preset, sumolib to read the network); a bad road is one :class:`ConfigError`."""
        return road_of(self, speed_limit_mps, prefix)


_DEFAULT_ROAD = RoadConfig()


@dataclass
class RoadMixConfig:
    """A distribution of roads (``env.mix``, :mod:`merge_rl.envs.road_mix`): each episode draws a road,
    a demand level (a factor of that road's capacity) and an AV share. The checkpoint stores it."""

    # each: a RoadConfig's fields, capacity_vph (the flow SUMO's drivers discharge from that road [veh/h]) and
    # an optional weight (how often it is drawn relative to the others; 1)
    roads: list[Any] = field(default_factory=list)
    demand: list[str] = field(default_factory=lambda: ["low", "medium", "high"])  # the levels drawn
    demand_factors: dict[str, float] = field(default_factory=lambda: {"low": 0.8, "medium": 1.0, "high": 1.2})
    av_share: list[float] = field(default_factory=lambda: [0.3, 0.9])  # drawn uniformly in [lo, hi]

    def validate(self, prefix: str = "env.mix") -> None:
        for i, entry in enumerate(self.roads):
            ok = hasattr(entry, "keys") and "capacity_vph" in entry
            check(ok, f"{prefix}.roads[{i}]", "must be a road's fields with capacity_vph", entry)
            unknown = set(entry) - {f.name for f in dataclasses.fields(RoadConfig)} - {"capacity_vph", "weight"}
            check(not unknown, f"{prefix}.roads[{i}]", f"has no field(s) {sorted(unknown)}", entry)
            positive(f"{prefix}.roads[{i}].capacity_vph", entry["capacity_vph"])
            positive(f"{prefix}.roads[{i}].weight", entry.get("weight", 1.0))
        check(len(self.demand) > 0, f"{prefix}.demand", "must name at least one level", self.demand)
        for level in self.demand:
            check(
                level in self.demand_factors,
                f"{prefix}.demand",
                f"levels must be keys of {prefix}.demand_factors {sorted(self.demand_factors)}",
                level,
            )
        for level, f in self.demand_factors.items():
            positive(f"{prefix}.demand_factors.{level}", f)
        lo_hi = list(self.av_share)
        check(
            len(lo_hi) == 2 and 0 <= lo_hi[0] <= lo_hi[1] <= 1,
            f"{prefix}.av_share",
            "must be [lo, hi] with 0 <= lo <= hi <= 1",
            self.av_share,
        )


@dataclass
class EnvConfig:
    """The merge scenario and its TorchRL environment (:mod:`merge_rl.envs.merge_env`) on its road (``road``)."""

    backend: Backend = Backend.libsumo
    control: Control = Control.rl
    # a registered action set (merge_rl.actions.ACTION_SETS): merge, the paper's binary action (with the local
    # observation); cooperative: (keep | merge) x (cruise | ease off), with the leader/follower observation;
    # cooperative_hold: those and a hold (the merge masked over the next hold_action_m)
    actions: ActionSet = ActionSet.merge
    # a registered observation (merge_rl.observation_registry.OBSERVATIONS): local, the paper's K nearest within
    # range; leader_follower, the leader and follower in the own and the adjacent lane (scenario=cooperative)
    observation: str = "local"
    # which lane changes SUMO still makes for an AV (AvLaneChanges): policy, none; sumo_off_merging, its own
    # cooperative / speed-gain / keep-right changes wherever the AV's lane need not merge; sumo_merges, those and,
    # on a merging lane, the merge itself whenever the policy allows it
    av_lane_changes: AvLaneChanges = AvLaneChanges.policy
    ease_off_decel_mps2: float = 1.0  # cooperative "ease off": the AV slows down at this rate over the decision
    # cooperative_hold's "hold": the AV keeps its lane and its merge is illegal over the next this many metres
    hold_action_m: float = 100.0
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
    # a distribution of roads drawn per episode (RoadMixConfig); no roads there: every episode on `road`
    mix: RoadMixConfig = field(default_factory=RoadMixConfig)

    def __post_init__(self) -> None:
        if isinstance(self.mix, dict):
            self.mix = RoadMixConfig(**self.mix)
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
        integer(f"{prefix}.max_agents", self.max_agents)
        integer(f"{prefix}.max_neighbours", self.max_neighbours)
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
            positive(f"{prefix}.{name}", getattr(self, name))
        finite(f"{prefix}.junction_guard_s", self.junction_guard_s)
        check(self.junction_guard_s >= 0, f"{prefix}.junction_guard_s", "must be >= 0 s", self.junction_guard_s)
        ratio = self.action_interval_s / self.step_length_s
        check(
            abs(ratio - round(ratio)) < 1e-6,
            f"{prefix}.action_interval_s",
            f"must be a multiple of step_length_s={self.step_length_s}",
            self.action_interval_s,
        )
        check(
            self.demand in self.demand_levels_vph,
            f"{prefix}.demand",
            f"must be one of {sorted(self.demand_levels_vph)}",
            self.demand,
        )
        for level, vph in self.demand_levels_vph.items():
            finite(f"{prefix}.demand_levels_vph.{level}", vph)
            check(vph >= 0, f"{prefix}.demand_levels_vph.{level}", "must be >= 0 veh/h", vph)
        for name in ("right_lane_share", "av_share", "flow_episode_jitter", "flow_segment_jitter", "merge_hold_share"):
            fraction(f"{prefix}.{name}", getattr(self, name))
        finite(f"{prefix}.time_to_teleport_s", self.time_to_teleport_s)
        finite(f"{prefix}.merge_broadcast_m", self.merge_broadcast_m)
        positive(f"{prefix}.hold_action_m", self.hold_action_m)
        positive(f"{prefix}.speed_limit_mps", self.speed_limit_mps)
        road = self.road_model
        L = road.approach_length_m
        check(
            0 <= self.merge_broadcast_m <= L,
            f"{prefix}.merge_broadcast_m",
            f"must be 0 (off) or a length within the approach (0, {L:g}] m",
            self.merge_broadcast_m,
        )
        check(
            getattr(self.actions, "value", self.actions) in ACTION_SETS,
            f"{prefix}.actions",
            f"must be one of {sorted(ACTION_SETS)} (registered action sets)",
            self.actions,
        )
        check(
            self.observation in OBSERVATIONS,
            f"{prefix}.observation",
            f"must be one of {sorted(OBSERVATIONS)} (registered observations)",
            self.observation,
        )
        need = OBSERVATIONS[self.observation]
        check(
            self.max_neighbours >= need.min_neighbours,
            f"{prefix}.max_neighbours",
            f"must be >= {need.min_neighbours} with {prefix}.observation={self.observation} ({need.needs})",
            self.max_neighbours,
        )
        self.reward.validate(f"{prefix}.reward")
        if self.mix.roads:
            self.mix.validate(f"{prefix}.mix")
        check_env(self, road, prefix)  # upper bounds from the road and the machine
        if self.route_file is not None:
            self._check_route_file(road, prefix)

    def _check_route_file(self, road: Road, prefix: str) -> None:
        """A user's route file: an absolute path (worker processes may start elsewhere), checked now."""
        path = self.route_file
        check(isinstance(path, str) and path.strip() != "", f"{prefix}.route_file", "must be a path or null", path)
        path = str(Path(path).expanduser().absolute())
        try:
            check_routes(path, {lane.edge for lane in road.lanes.values() if lane.kind != "internal"})
        except ScenarioFileError as e:
            raise ConfigError(f"{prefix}.route_file={path!r} {e}") from None
        self.route_file = path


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
