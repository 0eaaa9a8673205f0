"""The highway-merge scenario as a TorchRL ``EnvBase`` with padded, masked agent slots.

One decision step = ``env.steps_per_action`` SUMO steps. The road (``env.road``, a
:class:`~merge_rl.scenario.road.Road`) says everything geometric: each AV in its controlled zone
holds a slot of ``("agents", ...)``. Its action (``env.actions``):

- ``merge`` (the paper's): 0 keep lane / 1 request a merge toward the lane that continues (left
  or right, as the road says), executed by SUMO's lane-change model with safety gaps (lane-change
  mode 512); only AVs on a lane that must merge, with a lane beside it to merge into, have a choice.
  With ``env.av_lane_changes=sumo_merges`` a merge action instead allows SUMO's own (strategic) merge for
  the decision, and any other action holds the AV in its lane (docs/scenario.md).
- ``cooperative``: a lane intent (keep / change) times a longitudinal intent (cruise: SUMO's car
  following / ease off: slow down at ``env.ease_off_decel_mps2`` over the decision, through SUMO's
  safe speed control, so SUMO still prevents collisions); every AV has a choice. The lane change is the merge on a merging lane and, on a continuing lane beside
  one that merges, the *move over* away from it (where the road has a lane there; SUMO changes
  only when it is safe), the courtesy that LC2013's drivers show and mode 512 switches off. The
  observation is the leader and follower in the own and the adjacent lane
  (:func:`~merge_rl.envs.observation.leader_follower_view`). With ``env.control=lc2013`` SUMO's
  LC2013 makes every AV lane change and the lane intent is ignored, but the ease-off intent still
  acts (the ``lc2013`` rule never eases off; an oracle that meters on top of LC2013 does).
- ``cooperative_hold``: the cooperative set and a *hold* (action 4): keep the lane and make the merge
  illegal over the next ``env.hold_action_m`` metres, a late merge as one decision instead of one
  hold per decision (legal where a merge is, while the stretch ends ``env.stuck_distance_m`` before
  the merge point, so that no hold outlasts the lane).

The sets are data (:mod:`merge_rl.actions`): each action's lane and longitudinal intent and its
mask rule; the step and the action mask read them, so a registered set needs no line here.

Keys:

- ``("agents","ego")`` [N,3] ([N,4] with ``env.merge_broadcast_m`` > 0), ``("agents","neighbours")`` [N,K,4], ``("agents","neighbour_mask")``
  [N,K], ``("agents","mask")`` [N] (slot holds an acting AV), ``("agents","target_gaps")`` [N,2]
  (lead/lag time headways in the continuing lane, for the gap-acceptance rule only),
  ``("agents","action_mask")`` [N,A] (A = 2, 4 or 5 actions; legal actions, TorchRL's ``MaskedCategorical`` convention:
  keep is always legal, a merge request only on a merging lane and, for an AV drawn to be held
  (``env.merge_hold_share``), only once it is within its hold distance of the merge point),
  ``("agents","action")`` [N] in {0..A-1} (with the cooperative set, a move over is legal where the road has one),
  ``("agents","reward")`` [N,1], ``("agents","done"|"terminated")`` [N,1]: the vehicle left the
  zone during this step (its slot is masked next step and reusable the step after).
- root ``done``/``terminated``/``truncated`` [1]: the horizon ``env.episode_s`` (a truncation).
- ``"metrics"`` [M]: traffic counts over the step, named by ``METRICS`` (one packed vector,
  since per-leaf overhead dominates the step; :func:`metrics_dict` unpacks it).

Specs are built once from the config (the env pickles; SUMO starts lazily in ``_reset``); the
step clones a cached zero output and fills only live slots (TorchRL's PettingZoo pattern).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from merge_rl.actions import IDLE, action_set
from merge_rl.config import AvLaneChanges, Backend, CollisionAction, Control, EnvConfig
from merge_rl.envs import reward as rewards
from merge_rl.envs.delay import DelayLedger, scheduled_departures
from merge_rl.envs.observation import EGO_SPEED, OBSERVATIONS, LocalView, ObservationParams, merge_area_speed
from merge_rl.envs.road_mix import Draw, RoadMix, draw
from merge_rl.envs.slots import SlotTable
from merge_rl.envs.sumo_session import (
    VAR_LANE_ID,
    VAR_LANEPOSITION,
    VAR_SPEED,
    VAR_TIMELOSS,
    StepEvents,
    SumoOptions,
    SumoSession,
)
from merge_rl.scenario import AV_PREFIX, DemandSpec, write_routes
from merge_rl.scenario.demand import departure_lanes
from merge_rl.scenario.road import LANE_COLUMNS

_COL = {name: i for i, name in enumerate(LANE_COLUMNS)}

RL_LANE_CHANGE_MODE = 512  # no own lane-change decisions; TraCI requests respect safety gaps
DEFAULT_LANE_CHANGE_MODE = 1621  # SUMO's default (LC2013 decides)
# off merging lanes, where routes split or lanes lead off them: SUMO's strategic changes (to keep the
# route, e.g. onto an off-ramp) unless a TraCI request says otherwise; requests keep safety gaps
ROUTE_LANE_CHANGE_MODE = 513
# env.av_lane_changes=sumo_off_merging, off merging lanes: SUMO's strategic (1: it also keeps a speed-gain or
# keep-right change out of a lane that ends), cooperative (4), speed-gain (16) and keep-right (64) changes, each
# unless a TraCI request says otherwise; safety gaps kept (512)
SUMO_OWN_LANE_CHANGE_MODE = 512 + 1 + 4 + 16 + 64

QUEUE_GAP_M = 15.0  # the longest front-to-front spacing of two vehicles standing in one queue [m]

METRICS = (
    "sim_time",  # simulation time at the end of the step [s]
    "vehicles",  # vehicles in the network
    "agents",  # AVs holding a slot (acting next step)
    "departed",  # vehicles inserted during the step
    "arrived",  # vehicles that reached the end of the road
    "travel_time_sum",  # summed travel time of the arrived vehicles [s]
    "collisions",  # SUMO's collision count (physical contact)
    "emergency_brakes",  # SUMO's emergency-braking count (decel > env.emergency_decel_mps2)
    "teleports",  # vehicles teleported by SUMO (jams)
    "merges",  # vehicles inserted on a merging lane that reached a continuing one
    "merge_failures",  # vehicles inserted on a merging lane that vanished (teleport/collision) before merging
    # vehicles on merging lanes in the standing queue at their stop line: halted, the first within
    # env.stuck_distance_m of the line (a lane end, or a junction's stop line), each next within QUEUE_GAP_M
    "stuck",
    "overflow",  # AVs that found no free slot (left to SUMO's LC2013)
    "mean_speed",  # mean speed over the vehicles in the network [m/s]
    "av_collisions",  # AVs among the colliding vehicles
    "delay",  # delay accrued during the step by every due vehicle, waiting ones included [s] (envs/delay.py)
    "due",  # vehicles whose scheduled departure passed during the step
    "waiting",  # due vehicles not inserted yet (a jammed entry)
    "waiting_to_merge",  # of those, the ones that would enter on a lane that must merge (never got on: not merged)
    "lane_collisions",  # SUMO's collisions on a lane (rear-end, lane change), from its collision list
    "junction_collisions",  # SUMO's collisions inside a junction (--collision.check-junctions)
    *(f"reward_{term}" for term in rewards.TERMS),  # each weighted reward term, summed over the acting agents
)


def metric_names() -> tuple[str, ...]:
    """:data:`METRICS`, then ``reward_<term>`` of every other registered reward term (merge_rl.envs.reward)."""
    return METRICS + tuple(f"reward_{t}" for t in rewards.term_names() if t not in rewards.TERMS)


def metrics_dict(metrics: torch.Tensor) -> dict[str, torch.Tensor]:
    """``{name: tensor[...]}`` from a packed ``"metrics"`` tensor of shape ``[..., len(metric_names())]``."""
    return dict(zip(metric_names(), metrics.unbind(-1)))


def demand_spec(cfg: EnvConfig) -> DemandSpec:
    """The demand of ``cfg`` (its level's flow, lane and AV shares, jitter, horizon) for the route files."""
    return DemandSpec(
        flow_vph=cfg.flow_vph,
        merging_lane_share=cfg.right_lane_share,
        av_share=cfg.av_share,
        horizon_s=cfg.episode_s,
        episode_jitter=cfg.flow_episode_jitter,
        segment_jitter=cfg.flow_segment_jitter,
        segment_s=cfg.flow_segment_s,
        speed_limit_mps=cfg.speed_limit_mps,
    )


def sumo_options(cfg: EnvConfig, net_file: str, gui: bool = False) -> SumoOptions:
    """SUMO's command line for ``cfg`` on ``net_file``: what the env runs and the config check tries."""
    return SumoOptions(
        net_file=net_file,
        step_length_s=cfg.step_length_s,
        time_to_teleport_s=cfg.time_to_teleport_s,
        collision_action=CollisionAction(cfg.collision_action).value,
        emergency_decel_mps2=cfg.emergency_decel_mps2,
        gui=gui,
        extra_args=tuple(cfg.sumo_extra_args),
    )


def episode_seed(seed: int, episode: int) -> int:
    """The route seed of the ``episode``-th episode (from 0) after ``set_seed(seed)``."""
    state = np.random.SeedSequence([seed, episode]).generate_state(1)[0]
    return int(state % (2**31 - 1))


class MergeEnv(EnvBase):
    """SUMO highway merge with a varying number of AV agents (``max_agents`` padded slots)."""

    batch_locked = True

    def __init__(self, config: EnvConfig | None = None, seed: int = 0, device: str = "cpu") -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.config = cfg = config or EnvConfig()
        cfg.validate()
        self.session: SumoSession | None = None
        self.n_slots = N = cfg.max_agents
        K = cfg.max_neighbours
        self._mix = RoadMix(cfg) if cfg.mix.roads else None  # env.mix: a road drawn per episode
        self.draw: Draw | None = None  # the current episode's road, demand level and AV share (env.mix)
        self.action_set = acts = action_set(cfg.actions)  # env.actions: a registered set
        self.actions = acts.names
        self._changes, self._eases = acts.changes_lane, acts.eases_off  # indexed by the action
        self._any_ease = bool(acts.eases_off.any())  # else: the env never controls a speed
        self._always, self._with_change = acts.always_legal, acts.legal_with_lane_change
        self._holds, self._with_hold = acts.holds, acts.legal_with_hold
        self._obs = obs = OBSERVATIONS[cfg.observation]  # env.observation: a registered one
        self.base_ego_dim, self.neighbour_dim = obs.ego_dim, obs.neighbour_dim
        self.ego_dim = obs.ego_dim + (cfg.merge_broadcast_m > 0)  # + the merge area's speed, broadcast
        self._view = obs.view
        self._view_road = obs.road_keywords  # the road arrays it takes besides merged / merge_s / adjacent
        self._use(cfg)
        self.terms = rewards.term_names()  # the reward terms registered now, in the order they are summed
        self.metric_names = metric_names()
        self._make_specs(N, K)
        self.slots = SlotTable(N)
        self._seed = int(seed)
        self._episode = 0
        self.episode_seed: int | None = None
        self._workdir: Path | None = None
        self._rl = self.config.control in (Control.rl, "rl")
        lane_changes = AvLaneChanges(cfg.av_lane_changes)
        # SUMO's own lane changes off merging lanes; with sumo_merges also the merge, when the action allows it
        self._sumo_merges = self._rl and lane_changes == AvLaneChanges.sumo_merges
        self._sumo_own = self._sumo_merges or (self._rl and lane_changes == AvLaneChanges.sumo_off_merging)
        self._true, self._false = torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool)
        self.episode = _Episode(N)
        self.gui = False  # True before the first reset: sumo-gui instead of sumo (env.backend=traci)

    def _use(self, cfg: EnvConfig) -> None:
        """Drive on ``cfg``'s road, speed limit and demand: what a drawn road (``env.mix``) changes."""
        self.config = cfg
        self.road = cfg.road_model
        self.obs_params = ObservationParams(
            neighbour_range_m=cfg.neighbour_range_m,
            max_neighbours=cfg.max_neighbours,
            speed_limit_mps=cfg.speed_limit_mps,
            approach_length_m=self.road.approach_length_m,
        )
        self.demand = demand_spec(cfg)
        self._speed_scale = self._obs.speed_scale_mps or cfg.speed_limit_mps  # ego[EGO_SPEED] x this = m/s
        if self.session is not None:
            self.session.use_network(self.road.net_file)

    # -- specs ---------------------------------------------------------------------------
    def _make_specs(self, N: int, K: int) -> None:
        flag = dict(n=2, dtype=torch.bool)
        self.observation_spec = Composite(
            agents=Composite(
                ego=Unbounded((N, self.ego_dim)),
                neighbours=Unbounded((N, K, self.neighbour_dim)),
                neighbour_mask=Categorical(shape=(N, K), **flag),
                mask=Categorical(shape=(N,), **flag),
                target_gaps=Unbounded((N, 2)),
                action_mask=Categorical(shape=(N, len(self.actions)), **flag),
                shape=(N,),
            ),
            metrics=Unbounded((len(self.metric_names),)),
        )
        self.action_spec = Composite(agents=Composite(action=Categorical(len(self.actions), shape=(N,)), shape=(N,)))
        self.reward_spec = Composite(agents=Composite(reward=Unbounded((N, 1)), shape=(N,)))
        self.done_spec = Composite(
            done=Categorical(shape=(1,), **flag),
            terminated=Categorical(shape=(1,), **flag),
            truncated=Categorical(shape=(1,), **flag),
            agents=Composite(
                done=Categorical(shape=(N, 1), **flag),
                terminated=Categorical(shape=(N, 1), **flag),
                shape=(N,),
            ),
        )
        self._zero_reset = self.observation_spec.zero()
        self._zero_reset.update(self.full_done_spec.zero())
        self._zero_reset["agents", "action_mask"][:, IDLE] = True  # keep lane (and cruise) is always legal

    # -- lifecycle -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = int(seed) if seed is not None else 0
        self._episode = 0

    def _next_episode_seed(self) -> int:
        self._episode += 1
        return episode_seed(self._seed, self._episode - 1)

    def _ensure_session(self) -> SumoSession:
        if self.session is None:
            cfg = self.config
            self.session = SumoSession(
                sumo_options(cfg, self.road.net_file, gui=self.gui),
                backend=Backend(cfg.backend).value,
                depart_lane_change_modes={AV_PREFIX: RL_LANE_CHANGE_MODE} if self._rl else None,
            )
            self._workdir = Path(tempfile.mkdtemp(prefix="merge_rl_"))
        return self.session

    def route_file(self, seed: int) -> Path:
        """The route file of episode seed ``seed``: written from the demand, or ``env.route_file`` as given."""
        self._ensure_session()
        if self.config.route_file:
            return Path(self.config.route_file)
        return write_routes(
            self.demand, seed, self._workdir / f"routes_{seed}.rou.xml", self.road, self.config.drivers_config
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.episode_seed = seed = self._next_episode_seed()
        if self._mix is not None:
            self.draw = draw(self._mix.mix, seed)
            self._use(self._mix.variant(self.draw))
        session = self._ensure_session()
        route = self.route_file(seed)
        session.reset(route, seed)
        schedule = scheduled_departures(route)
        entries = departure_lanes(route)
        if not self.config.route_file:
            route.unlink(missing_ok=True)  # SUMO has read it; a user's own file stays
        self.slots.reset()
        self.episode = _Episode(self.n_slots, seed, DelayLedger(schedule))
        lanes = self.road.lanes
        self.episode.merging_entries = frozenset(
            v for v, lane in entries.items() if lane in lanes and lanes[lane].merging
        )
        return self._zero_reset.clone()

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)
            self._workdir = None
        super().close(raise_if_closed=raise_if_closed)

    # -- step ----------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, session = self.config, self.session
        if self._rl or self._any_ease:  # under env.control=lc2013 only the ease-off intent acts
            action = tensordict.get(("agents", "action")).numpy()
            ep = self.episode
            legal, change = ep.change_legal, ep.change_dir
            for slot, vid in self.slots.occupied():
                a = int(action[slot])
                if self._rl and self._holds[a] and ep.hold_legal[slot]:  # a hold: no merge over the next metres
                    ep.hold_m[slot] = ep.distance_m[slot] - cfg.hold_action_m
                if self._sumo_merges:  # the merge allowed (SUMO's own, mode 597) or held (512) for this decision
                    self._allow_merge(vid, bool(self._changes[a] and legal[slot]))
                elif self._rl and self._changes[a] and legal[slot]:  # a merge (or move-over) request; illegal: ignored
                    session.request_lane_change(vid, int(change[slot]), cfg.action_interval_s)
                if not self._any_ease:
                    continue
                if self._eases[a] and not ep.guarded[slot]:  # ease off: slow down smoothly over the decision
                    target = max(0.0, ep.speed[slot] - cfg.ease_off_decel_mps2 * cfg.action_interval_s)
                    session.slow_down(vid, target, cfg.action_interval_s)
                    ep.easing.add(vid)
                elif vid in ep.easing:  # cruise again (or near a junction): SUMO's car following takes over
                    session.release_speed(vid)
                    ep.easing.discard(vid)
        events = session.advance(cfg.steps_per_action)
        return self._observe(events)

    def _allow_merge(self, vid: str, allowed: bool) -> None:
        """``env.av_lane_changes=sumo_merges``: a merging-lane AV may make SUMO's own merge (mode 597) or is
        held in its lane (512); the mode is sent only when it changes."""
        allowing = self.episode.merge_allowed
        if allowed == (vid in allowing):
            return
        if allowed:
            allowing.add(vid)
            self.session.set_lane_change_mode(vid, SUMO_OWN_LANE_CHANGE_MODE)
        else:
            allowing.discard(vid)
            self.session.set_lane_change_mode(vid, RL_LANE_CHANGE_MODE)

    @classmethod
    def _complete_done(cls, done_spec: Composite, data: TensorDictBase) -> TensorDictBase:
        """No-op: ``_observe`` always writes every done key with its full shape.

        TorchRL's generic completion walks the done spec on every step (~0.1 ms here, a sizeable
        share of a decision step); it is only needed by envs that omit done keys.
        """
        return data

    def _observe(self, ev: StepEvents) -> TensorDictBase:
        """The step output, as the data flows: SUMO read -> slots -> observation -> reward -> metrics."""
        now = self.session.time  # one read per step: the ledger, the counts and the horizon
        road = self._read_road(ev, now)
        self.episode.road = road  # the latest read, for callbacks (evaluation's trajectory recorder)
        merges, failures = self._count_merges(ev, road)
        if self._rl and (self._sumo_own or self.road.route_lane_changes):
            self._hand_over_lane_changes(road)
        acting, leaving, nxt, overflow = self._update_slots(road)
        counts = self._count_step(now)
        # one vectorised pass over the AVs that need an observation (next) or a reward (acting)
        rows = nxt + [(s, v) for s, v in leaving if v in road.index]
        row_vehicles = [road.index[v] for _, v in rows]  # their rows in the road arrays (next ones first)
        view = self._view(
            road.x,
            road.speed,
            road.lane,
            road.av,
            row_vehicles,
            self.obs_params,
            with_gaps=True,
            merged=~road.merging,
            merge_s=road.merge_s,
            adjacent=road.adjacent,
            **{k: getattr(road, k) for k in self._view_road},
        )
        agents = self._observation(view, nxt, road, row_vehicles)
        agents["reward"], reward_sums = self._reward(view, rows, acting, ev, counts)
        agent_done = np.zeros((self.n_slots, 1), bool)
        agent_done[[s for s, _ in leaving]] = True
        agents["done"], agents["terminated"] = agent_done, agent_done.copy()
        metrics = self._metrics(ev, road, len(nxt), merges, failures, overflow, reward_sums, counts)
        done = self._true if now >= self.config.episode_s - 1e-6 else self._false
        # TensorDict._new_unsafe skips the per-leaf validation that TensorDict() performs: every
        # leaf here is built with its spec's shape and dtype, and validation costs ~15% of a step.
        agents = TensorDict._new_unsafe(
            {k: torch.from_numpy(v) for k, v in agents.items()}, batch_size=(self.n_slots,), device=self.device
        )
        return TensorDict._new_unsafe(
            {
                "agents": agents,
                "done": done.clone(),
                "terminated": self._false.clone(),
                "truncated": done.clone(),
                "metrics": torch.from_numpy(metrics),
            },
            batch_size=(),
            device=self.device,
        )

    def _read_road(self, ev: StepEvents, now: float) -> "_Road":
        """Every vehicle on the road's lanes, as arrays (teleporting vehicles report no lane: skipped)."""
        veh = self.session.vehicles()
        ep = self.episode
        ep.depart_time.update(ev.depart_times)
        ledger = ep.delay
        ledger.advance(now)
        for vid, t in ev.depart_times.items():  # read after the step in which SUMO inserted it, at t - dt
            ledger.insert(vid, t - self.config.step_length_s)
        for vid, r in veh.items():
            ledger.read_time_loss(vid, r[VAR_TIMELOSS])
        row_of = self.road.lane_row
        rows_v = [(vid, r) for vid, r in veh.items() if r[VAR_LANE_ID] in row_of]
        ids = [vid for vid, _ in rows_v]
        n = len(rows_v)
        lanes = self.road.table[np.fromiter((row_of[r[VAR_LANE_ID]] for _, r in rows_v), np.int64, n)]
        pos = np.fromiter((r[VAR_LANEPOSITION] for _, r in rows_v), np.float64, n)
        s = lanes[:, _COL["s0"]] + np.minimum(pos * lanes[:, _COL["scale"]], lanes[:, _COL["length"]])
        return _Road(
            ids=ids,
            index=dict(zip(ids, range(n))),
            x=s,
            speed=np.fromiter((r[VAR_SPEED] for _, r in rows_v), np.float64, n),
            on_approach=(lanes[:, _COL["in_zone"]] > 0) & (s <= self.road.zone_end_s + 1e-9),
            lane=lanes[:, _COL["lateral"]].astype(np.int64),
            merging=lanes[:, _COL["merging"]] > 0,
            merge_s=lanes[:, _COL["merge_s"]],
            stop_s=lanes[:, _COL["stop_s"]],
            junction_s=lanes[:, _COL["junction_s"]],
            junction_end_s=lanes[:, _COL["junction_end_s"]],
            change=np.where(
                lanes[:, _COL["merging"]] > 0, lanes[:, _COL["merge_dir"]], lanes[:, _COL["move_dir"]]
            ).astype(np.int64),
            adjacent=lanes[:, _COL["adjacent"]].astype(np.int64),
            lanes_left=lanes[:, _COL["lanes_left"]],
            lanes_right=lanes[:, _COL["lanes_right"]],
            av=np.array([vid.startswith(AV_PREFIX) for vid in ids], dtype=bool),
        )

    def _count_merges(self, ev: StepEvents, road: "_Road") -> tuple[int, int]:
        """Vehicles inserted on a merging lane must reach a continuing one: merges and failures."""
        ep = self.episode
        for vid in ev.departed:
            i = road.index.get(vid)
            if i is not None and road.merging[i]:
                ep.right_unmerged.add(vid)
        merges = failures = 0
        for vid in ev.teleported:  # a teleport is not a merge, wherever SUMO puts the vehicle back
            if vid in ep.right_unmerged:
                ep.right_unmerged.discard(vid)
                failures += 1
        for vid in list(ep.right_unmerged):
            i = road.index.get(vid)
            if i is None or not road.merging[i]:
                ep.right_unmerged.discard(vid)
                if i is None:
                    failures += 1
                else:
                    merges += 1
        return merges, failures

    def _hand_over_lane_changes(self, road: "_Road") -> None:
        """AVs off merging lanes get back the lane changes SUMO keeps: the route's (an exit, a
        diverge) and, with ``env.av_lane_changes=sumo_off_merging``, its cooperative, speed-gain and
        keep-right ones. The merge stays the policy's: an AV that comes onto a merging lane again is
        back to mode 512 there."""
        kept, overflow, allowing = self.episode.route_kept, self.episode.overflow, self.episode.merge_allowed
        if self._sumo_own:
            mode = SUMO_OWN_LANE_CHANGE_MODE
        else:
            mode = ROUTE_LANE_CHANGE_MODE
        for i in np.flatnonzero(road.av & ~road.merging).tolist():
            vid = road.ids[i]
            if vid not in kept and vid not in overflow:  # an overflowing AV has all of LC2013 already
                kept.add(vid)
                allowing.discard(vid)  # merged: off the merging lane its mode is the kept one
                self.session.set_lane_change_mode(vid, mode)
        if self._sumo_own and kept:
            for i in np.flatnonzero(road.av & road.merging).tolist():
                vid = road.ids[i]
                if vid in kept and vid not in overflow:
                    kept.discard(vid)
                    self.session.set_lane_change_mode(vid, RL_LANE_CHANGE_MODE)

    def _update_slots(self, road: "_Road"):
        """Acting at t -> continuing or leaving (left the zone or vanished); then new AVs take slots.

        Returns ``(acting, leaving, next, overflow)``: ``(slot, vehicle)`` lists and the AVs that
        found no free slot this step (handed to SUMO's LC2013).
        """
        slots, ep = self.slots, self.episode
        acting = slots.occupied()
        leaving = [(s, v) for s, v in acting if v not in road.index or not road.on_approach[road.index[v]]]
        for s, v in leaving:
            slots.release(s)
            if v in ep.easing:  # out of the controlled zone: back to SUMO's car following
                ep.easing.discard(v)
                if v in road.index:
                    self.session.release_speed(v)
        overflow = 0
        for i in np.flatnonzero(road.av & road.on_approach).tolist():
            vid = road.ids[i]
            if vid in slots.slot_of or vid in ep.overflow:
                continue
            slot = slots.assign(vid)
            if slot is None:
                overflow += 1
                ep.overflow.add(vid)
                if self._rl:
                    self.session.set_lane_change_mode(vid, DEFAULT_LANE_CHANGE_MODE)
            else:
                ep.hold_m[slot] = self._draw_hold()
        slots.end_step()
        return acting, leaving, slots.occupied(), overflow

    def _draw_hold(self) -> float:
        """Distance to the merge point from which a newly arrived AV may request a merge.

        With probability ``env.merge_hold_share`` the AV is held: a merge becomes legal only
        within ``U(0, d)`` of the merge point (d = ``env.reward.merge_threshold_m``), so it reaches
        the lane end unmerged, the states where the merge decision matters most (exploring
        starts for training). Otherwise it may request a merge anywhere on the ending lane.
        """
        share = self.config.merge_hold_share
        if share <= 0.0:
            return np.inf
        rng = self.episode.rng
        if rng.random() >= share:
            return np.inf
        return float(rng.uniform(0.0, self.config.reward.merge_threshold_m))

    def _observation(self, view: LocalView, nxt, road: "_Road", row_vehicles) -> dict[str, np.ndarray]:
        """The ``("agents", ...)`` observation arrays of the AVs acting next (``view``'s first rows;
        ``row_vehicles``: the road-array index of each of ``view``'s rows)."""
        N, K, cfg = self.n_slots, self.config.max_neighbours, self.config
        out = {
            "ego": np.zeros((N, self.ego_dim), np.float32),
            "neighbours": np.zeros((N, K, self.neighbour_dim), np.float32),
            "neighbour_mask": np.zeros((N, K), bool),
            "mask": np.zeros(N, bool),
            "target_gaps": np.zeros((N, 2), np.float32),
            "action_mask": np.zeros((N, len(self.actions)), bool),
        }
        out["action_mask"][:, IDLE] = True  # keep lane: always legal (the only action of an empty slot)
        change_legal, hold_legal = np.zeros(N, bool), np.zeros(N, bool)
        n = len(nxt)
        if n:
            sl = [s for s, _ in nxt]
            out["ego"][sl, : self.base_ego_dim] = view.ego[:n]
            if cfg.merge_broadcast_m > 0:
                out["ego"][sl, self.base_ego_dim] = merge_area_speed(
                    road.x, road.speed, self.road.merge_points, cfg.merge_broadcast_m, cfg.speed_limit_mps
                )
            out["neighbours"][sl] = view.neighbours[:n]
            out["neighbour_mask"][sl] = view.neighbour_mask[:n]
            out["mask"][sl] = True
            out["target_gaps"][sl] = view.target_gaps[:n]
            self.episode.speed[sl] = view.ego[:n, EGO_SPEED] * self._speed_scale
            change = road.change[row_vehicles[:n]]
            self.episode.change_dir[sl] = change
            # a merge request only from a merging lane with a lane to merge into (and, for a held AV,
            # within its hold distance); with a move-over set (cooperative), a move over where the road has one
            merging, distance = ~view.merged[:n], view.distance_m[:n]
            merge_legal = merging & (change != 0) & (distance <= self.episode.hold_m[sl])
            legal = merge_legal.copy()
            if self.action_set.move_over and not self._sumo_own:  # else SUMO's own cooperative changes move over
                legal |= ~merging & (change != 0)
            change_legal[sl] = legal
            # a hold where a merge is, when its stretch ends env.stuck_distance_m before the merge point
            hold = merge_legal & (distance - cfg.hold_action_m >= cfg.stuck_distance_m)
            hold_legal[sl] = hold
            self.episode.distance_m[sl] = distance
            # each action by its mask rule: always, where the lane change is legal, or where a hold is;
            # easing off nowhere near a junction whose link has foes (see guarded_near_junction)
            out["action_mask"][sl] = (
                self._always | (self._with_change & legal[:, None]) | (self._with_hold & hold[:, None])
            )
            if self._any_ease and cfg.junction_guard_s > 0:
                rows = row_vehicles[:n]
                guarded = guarded_near_junction(road, rows, cfg.junction_guard_s)
                self.episode.guarded[sl] = guarded
                out["action_mask"][sl] &= ~(self._eases[None, :] & guarded[:, None])
        self.episode.change_legal, self.episode.hold_legal = change_legal, hold_legal
        return out

    def _count_step(self, now: float) -> "_StepCounts":
        """SUMO's safety counters and the delay ledger over the step (read once: reward and metrics)."""
        session, ep = self.session, self.episode
        collisions, brakes = session.statistic("safety.collisions"), session.statistic("safety.emergencyBraking")
        due = ep.delay.due
        counts = _StepCounts(
            now=now,
            collisions=collisions - ep.collisions,
            emergency_brakes=brakes - ep.emergency_brakes,
            delay_s=ep.delay.step(now),
            due=due - ep.due,
            waiting=ep.delay.waiting,
        )
        ep.collisions, ep.emergency_brakes, ep.due = collisions, brakes, due
        return counts

    def _reward(
        self, view: LocalView, rows, acting, ev: StepEvents, counts: "_StepCounts"
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(reward [N, 1], weighted term sums [len(self.terms)])`` of the agents that acted this step.

        ``rows`` are ``view``'s ``(slot, vehicle)`` rows; a vehicle that vanished (teleport,
        removal) has no row and earns only its collision term.
        """
        cfg = self.config.reward
        collided = np.array([v in ev.colliding for _, v in rows], dtype=bool)
        ctx = rewards.StepContext(
            view, collided, counts.delay_s, self.config.action_interval_s, len(ev.arrived), counts.emergency_brakes, cfg
        )
        agent, team = rewards.step_terms(ctx)
        w = rewards.weights(cfg)
        weighted = {name: w[name] * value for name, value in agent.items()}
        team_terms = {name: w[name] * value for name, value in team.items()}
        row_of = {s: j for j, (s, _) in enumerate(rows)}
        reward = np.zeros((self.n_slots, 1), np.float32)
        sums = np.zeros(len(self.terms))
        for s, v in acting:
            j = row_of.get(s)
            if j is None:
                terms = [
                    w["collision"]
                    if (v in ev.colliding and name == "collision")
                    else (team_terms[name] if name in team_terms else 0.0)
                    for name in self.terms
                ]
            else:
                terms = [weighted[name][j] if name in weighted else team_terms[name] for name in self.terms]
            reward[s] = sum(terms)
            sums += terms
        return reward, sums

    def _metrics(
        self, ev: StepEvents, road: "_Road", n_agents, merges, failures, overflow, reward_sums, counts: "_StepCounts"
    ) -> np.ndarray:
        """The packed ``metrics`` vector of the step (names in :data:`METRICS`)."""
        cfg, ep = self.config, self.episode
        travel = sum(ev.arrive_times[v] - ep.depart_time.pop(v, ev.arrive_times[v]) for v in ev.arrived)
        speed = road.speed
        stuck = standing_queue(road, cfg.stuck_speed_mps, cfg.stuck_distance_m)
        waiting = ep.delay.waiting_ids
        waiting_to_merge = sum(1 for v in waiting if v in ep.merging_entries)
        junction = sum(1 for c in ev.collisions if c[0] == "junction")
        V = len(road.ids)
        return np.array(
            (
                counts.now,
                V,
                n_agents,
                len(ev.departed),
                len(ev.arrived),
                travel,
                counts.collisions,
                counts.emergency_brakes,
                len(ev.teleported),
                merges,
                failures,
                stuck,
                overflow,
                float(speed.sum()) / max(V, 1),
                sum(1 for v in ev.colliding if v.startswith(AV_PREFIX)),
                counts.delay_s,
                counts.due,
                counts.waiting,
                waiting_to_merge,
                len(ev.collisions) - junction,
                junction,
                *reward_sums,
            ),
            np.float32,
        )


def guarded_near_junction(road: "_Road", rows, guard_s: float) -> np.ndarray:
    """Whether each of the vehicles ``rows`` (road-array rows) is near or inside a junction whose link has
    foes: within ``guard_s`` seconds of travel at its speed (and 10 m) of the junction, or on its internal
    lanes. SUMO schedules a junction's foes by each vehicle's own approach (when it arrives, when it has
    left); a speed command from outside after they have decided makes those times wrong, and a foe that
    went on them meets it inside the junction. So the env gives no speed command there."""
    x, v = road.x[rows], road.speed[rows]
    start, end = road.junction_s[rows], road.junction_end_s[rows]
    return (x >= start - np.maximum(v * guard_s, 10.0)) & (x <= end + 1e-6)


def standing_queue(road: "_Road", halted_mps: float, near_m: float) -> int:
    """Vehicles on merging lanes standing in a queue at their stop line, wherever the line is (a lane's end,
    or the stop line of the junction a lane joins through): per lane, the halted vehicle nearest the line
    within ``near_m`` of it, and every halted one behind it within :data:`QUEUE_GAP_M` of the one ahead."""
    halted = np.flatnonzero(road.merging & (road.speed < halted_mps))
    if halted.size == 0:
        return 0
    n = 0
    for key in set(zip(road.lane[halted].tolist(), road.stop_s[halted].tolist())):
        on = halted[(road.lane[halted] == key[0]) & (road.stop_s[halted] == key[1])]
        xs = np.sort(road.x[on])[::-1]
        if xs[0] < key[1] - near_m:
            continue
        k = 1
        while k < len(xs) and xs[k - 1] - xs[k] <= QUEUE_GAP_M:
            k += 1
        n += k
    return n


class _StepCounts(NamedTuple):
    """Counts over one decision step, shared by the reward and the metrics."""

    now: float  # simulation time at the end of the step [s]
    collisions: float
    emergency_brakes: float
    delay_s: float  # delay accrued by every due vehicle (envs/delay.py)
    due: int  # vehicles that became due
    waiting: int  # due vehicles not inserted yet


class _Road(NamedTuple):
    """Every vehicle on the road at one decision step, as arrays over vehicles."""

    ids: list
    index: dict
    x: np.ndarray  # route coordinate s of the front [m] (merge_rl.scenario.road)
    speed: np.ndarray  # [m/s]
    on_approach: np.ndarray  # bool: in the controlled zone
    lane: np.ndarray  # lateral lane, 0 = the rightmost
    merging: np.ndarray  # bool: on a lane that must merge
    merge_s: np.ndarray  # the merge point its lane drives toward [m]
    stop_s: np.ndarray  # merging lanes: the line its unmerged vehicles queue at [m] (Road.stop_s)
    junction_s: np.ndarray  # where its way enters a junction through a link with foes [m]; inf: none ahead
    junction_end_s: np.ndarray  # where that link's internal lanes end [m]
    change: np.ndarray  # the lane change of a merge (merging lanes) or a move over (others); 0: none
    adjacent: np.ndarray  # the lateral lane its leader / follower view calls adjacent
    lanes_left: np.ndarray  # car lanes beside its lane on its edge, to the left
    lanes_right: np.ndarray  # ... and to the right
    av: np.ndarray  # bool


class _Episode:
    """Per-episode bookkeeping, kept out of ``EnvBase.__setattr__`` (costly on the hot path)."""

    def __init__(self, n_slots: int, seed: int = 0, delay: DelayLedger | None = None) -> None:
        self.change_dir = np.zeros(n_slots, np.int64)  # each slot's lane change (+1 left, -1 right)
        self.change_legal = np.zeros(n_slots, bool)  # the last observation's lane-change legality
        self.hold_legal = np.zeros(n_slots, bool)  # ... and hold legality (env.actions=cooperative_hold)
        self.distance_m = np.zeros(n_slots)  # each slot's distance to its merge point at the last step [m]
        self.speed = np.zeros(n_slots)  # speed of each slot's AV at the last step [m/s]
        self.easing: set[str] = set()  # AVs whose speed the env controls (cooperative: easing off)
        self.hold_m = np.full(n_slots, np.inf)  # a merge is legal within this distance of the merge point
        self.guarded = np.zeros(n_slots, bool)  # near or inside a junction with foes: no easing off (no speed command)
        self.rng = np.random.default_rng([seed, 7])  # draws the holds (its own stream: demand untouched)
        self.overflow: set[str] = set()  # AVs that found no slot (left to SUMO)
        self.route_kept: set[str] = set()  # AVs off merging lanes that make SUMO's kept lane changes themselves
        self.merge_allowed: set[str] = set()  # env.av_lane_changes=sumo_merges: merging-lane AVs SUMO may merge now
        self.right_unmerged: set[str] = set()  # vehicles on the ending lane, not merged yet
        self.merging_entries: frozenset[str] = frozenset()  # vehicles scheduled to enter on a merging lane
        self.depart_time: dict[str, float] = {}
        self.delay = delay or DelayLedger({})  # every due vehicle's delay (envs/delay.py)
        self.road: _Road | None = None  # the latest read of every vehicle on the road
        self.due = 0  # vehicles due at the last step
        self.collisions = 0.0  # SUMO's cumulative counters at the last step
        self.emergency_brakes = 0.0
