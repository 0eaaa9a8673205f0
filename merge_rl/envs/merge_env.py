"""The highway-merge scenario as a TorchRL ``EnvBase`` with padded, masked agent slots.

One decision step = ``env.steps_per_action`` SUMO steps. Each AV on the approach edge (the
controlled zone) holds a slot of ``("agents", ...)``; its action is 0 keep lane / 1 request a merge
left, executed by SUMO's lane-change model with safety gaps (lane-change mode 512). Keys:

- ``("agents","ego")`` [N,3], ``("agents","neighbours")`` [N,K,4], ``("agents","neighbour_mask")``
  [N,K], ``("agents","mask")`` [N] (slot holds an acting AV), ``("agents","target_gaps")`` [N,2]
  (lead/lag time headways in the continuing lane, for the gap-acceptance rule only), ``("agents","action")`` [N] in {0,1},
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

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from merge_rl.config import Control, EnvConfig
from merge_rl.envs.observation import EGO_DIM, NEIGHBOUR_DIM, ObservationParams, local_view, target_lane_gaps
from merge_rl.envs.slots import SlotTable
from merge_rl.envs.sumo_session import (
    VAR_LANE_INDEX,
    VAR_POSITION,
    VAR_ROAD_ID,
    VAR_SPEED,
    StepEvents,
    SumoOptions,
    SumoSession,
)
from merge_rl.scenario import APPROACH_EDGE, AV_PREFIX, DemandSpec, RoadGeometry, build_network, is_av, write_routes

RL_LANE_CHANGE_MODE = 512  # no own lane-change decisions; TraCI requests respect safety gaps
DEFAULT_LANE_CHANGE_MODE = 1621  # SUMO's default (LC2013 decides)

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
    "merges",  # right-lane vehicles that reached the continuing lane
    "merge_failures",  # right-lane vehicles that vanished (teleport/collision) before merging
    "stuck",  # right-lane vehicles currently halted at the lane end
    "overflow",  # AVs that found no free slot (left to SUMO's LC2013)
    "mean_speed",  # mean speed over the vehicles in the network [m/s]
    "av_collisions",  # AVs among the colliding vehicles
)


def metrics_dict(metrics: torch.Tensor) -> dict[str, torch.Tensor]:
    """``{name: tensor[...]}`` from a packed ``"metrics"`` tensor of shape ``[..., len(METRICS)]``."""
    return dict(zip(METRICS, metrics.unbind(-1)))


class MergeEnv(EnvBase):
    """SUMO highway merge with a varying number of AV agents (``max_agents`` padded slots)."""

    batch_locked = True

    def __init__(self, config: EnvConfig | None = None, seed: int = 0, device: str = "cpu") -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.config = cfg = config or EnvConfig()
        cfg.validate()
        self.n_slots = N = cfg.max_agents
        K = cfg.max_neighbours
        self.obs_params = ObservationParams(
            neighbour_range_m=cfg.neighbour_range_m,
            max_neighbours=K,
            speed_limit_mps=cfg.speed_limit_mps,
            approach_length_m=cfg.approach_length_m,
            merge_threshold_m=cfg.reward.merge_threshold_m,
            w_speed=cfg.reward.w_speed,
            w_merge=cfg.reward.w_merge,
        )
        self.demand = DemandSpec(
            flow_vph=cfg.flow_vph,
            right_lane_share=cfg.right_lane_share,
            av_share=cfg.av_share,
            horizon_s=cfg.episode_s,
            episode_jitter=cfg.flow_episode_jitter,
            segment_jitter=cfg.flow_segment_jitter,
            segment_s=cfg.flow_segment_s,
            speed_limit_mps=cfg.speed_limit_mps,
        )
        self._make_specs(N, K)
        self.session: SumoSession | None = None
        self.slots = SlotTable(N)
        self._seed = int(seed)
        self._episode = 0
        self.episode_seed: int | None = None
        self._workdir: Path | None = None

    # -- specs ---------------------------------------------------------------------------
    def _make_specs(self, N: int, K: int) -> None:
        flag = dict(n=2, dtype=torch.bool)
        self.observation_spec = Composite(
            agents=Composite(
                ego=Unbounded((N, EGO_DIM)),
                neighbours=Unbounded((N, K, NEIGHBOUR_DIM)),
                neighbour_mask=Categorical(shape=(N, K), **flag),
                mask=Categorical(shape=(N,), **flag),
                target_gaps=Unbounded((N, 2)),
                shape=(N,),
            ),
            metrics=Unbounded((len(METRICS),)),
        )
        self.action_spec = Composite(agents=Composite(action=Categorical(2, shape=(N,)), shape=(N,)))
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

    # -- lifecycle -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = int(seed) if seed is not None else 0
        self._episode = 0

    def _next_episode_seed(self) -> int:
        state = np.random.SeedSequence([self._seed, self._episode]).generate_state(1)[0]
        self._episode += 1
        return int(state % (2**31 - 1))

    def _ensure_session(self) -> SumoSession:
        if self.session is None:
            cfg = self.config
            net = build_network(RoadGeometry(cfg.approach_length_m, cfg.downstream_length_m, cfg.speed_limit_mps))
            opts = SumoOptions(
                net_file=str(net),
                step_length_s=cfg.step_length_s,
                time_to_teleport_s=cfg.time_to_teleport_s,
                collision_action=getattr(cfg.collision_action, "value", cfg.collision_action),
                emergency_decel_mps2=cfg.emergency_decel_mps2,
                gui=getattr(self, "gui", False),
                extra_args=tuple(cfg.sumo_extra_args),
            )
            rl = cfg.control is Control.rl or cfg.control == "rl"
            self.session = SumoSession(
                opts,
                backend=getattr(cfg.backend, "value", cfg.backend),
                depart_lane_change_modes={AV_PREFIX: RL_LANE_CHANGE_MODE} if rl else None,
            )
            self._workdir = Path(tempfile.mkdtemp(prefix="merge_rl_"))
        return self.session

    def route_file(self, seed: int) -> Path:
        """Write (and return) the route file of episode seed ``seed``."""
        self._ensure_session()
        return write_routes(self.demand, seed, self._workdir / f"routes_{seed}.rou.xml")

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        session = self._ensure_session()
        self.episode_seed = seed = self._next_episode_seed()
        route = self.route_file(seed)
        session.reset(route, seed)
        route.unlink(missing_ok=True)  # SUMO has read it
        self.slots.reset()
        self._lane = np.zeros(self.n_slots, np.int64)  # lane of each slot's AV at the last step
        self._overflow: set[str] = set()
        self._right_unmerged: set[str] = set()
        self._depart_time: dict[str, float] = {}
        self._stats = (0.0, 0.0)
        return self._zero_reset.clone()

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)
            self._workdir = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older signature
            super().close()

    # -- step ----------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, session = self.config, self.session
        if cfg.control is Control.rl or cfg.control == "rl":
            action = tensordict.get(("agents", "action")).numpy()
            for slot, vid in self.slots.occupied():
                if action[slot] == 1 and self._lane[slot] == 0:
                    session.request_lane_change(vid, 1, cfg.action_interval_s)
        events = session.advance(cfg.steps_per_action)
        return self._observe(events)

    def _observe(self, ev: StepEvents) -> TensorDictBase:
        cfg, session, slots = self.config, self.session, self.slots
        rl = cfg.control is Control.rl or cfg.control == "rl"
        veh = session.vehicles()
        now = session.time
        self._depart_time.update(ev.depart_times)

        # arrays over every vehicle on the road (teleporting vehicles report no road: skipped)
        ids = [vid for vid, r in veh.items() if r[VAR_ROAD_ID]]
        V = len(ids)
        x = np.empty(V)
        speed = np.empty(V)
        lane = np.empty(V, np.int64)
        on_approach = np.empty(V, bool)
        for i, vid in enumerate(ids):
            r = veh[vid]
            x[i] = r[VAR_POSITION][0]
            speed[i] = r[VAR_SPEED]
            on_approach[i] = a = r[VAR_ROAD_ID] == APPROACH_EDGE
            lane[i] = r[VAR_LANE_INDEX] if a else 1
        index = {vid: i for i, vid in enumerate(ids)}
        av = np.fromiter((is_av(v) for v in ids), bool, V)

        for vid in ev.departed:  # vehicles inserted on the ending lane must merge
            i = index.get(vid)
            if i is not None and lane[i] == 0:
                self._right_unmerged.add(vid)
        merges = failures = 0
        for vid in list(self._right_unmerged):
            i = index.get(vid)
            if i is None:
                failures += 1
                self._right_unmerged.discard(vid)
            elif lane[i] == 1:
                merges += 1
                self._right_unmerged.discard(vid)

        # slots: acting at t (before this step) -> continuing or leaving; then new arrivals
        acting = slots.occupied()
        leaving = [(s, v) for s, v in acting if v not in index or not on_approach[index[v]]]
        for s, _ in leaving:
            slots.release(s)
        overflow = 0
        for i in np.flatnonzero(av & on_approach):
            vid = ids[i]
            if vid not in slots.slot_of and vid not in self._overflow:
                if slots.assign(vid) is None:
                    overflow += 1
                    self._overflow.add(vid)
                    if rl:
                        session.set_lane_change_mode(vid, DEFAULT_LANE_CHANGE_MODE)
        slots.end_step()
        nxt = slots.occupied()

        # one vectorised pass over every AV that needs an observation or a reward
        present_leaving = [(s, v) for s, v in leaving if v in index]
        rows = nxt + present_leaving
        nxt_idx = [index[v] for _, v in nxt]
        view = local_view(x, speed, lane, av, nxt_idx + [index[v] for _, v in present_leaving], self.obs_params)
        reward_rows = view.reward(self.obs_params)

        N = self.n_slots
        ego = np.zeros((N, EGO_DIM), np.float32)
        neighbours = np.zeros((N, self.config.max_neighbours, NEIGHBOUR_DIM), np.float32)
        neighbour_mask = np.zeros((N, self.config.max_neighbours), bool)
        mask = np.zeros(N, bool)
        gaps = np.zeros((N, 2), np.float32)
        n_next = len(nxt)
        if n_next:
            sl = [s for s, _ in nxt]
            ego[sl] = view.ego[:n_next]
            neighbours[sl] = view.neighbours[:n_next]
            neighbour_mask[sl] = view.neighbour_mask[:n_next]
            mask[sl] = True
            gaps[sl] = target_lane_gaps(x, speed, lane, nxt_idx)
            self._lane[sl] = lane[nxt_idx]
        reward = np.zeros((N, 1), np.float32)
        row_of = {s: j for j, (s, _) in enumerate(rows)}
        penalty = cfg.reward.collision_penalty
        for s, v in acting:  # a vanished vehicle (teleport, removal) earns only the penalty
            j = row_of.get(s)
            reward[s] = (reward_rows[j] if j is not None else 0.0) - (penalty if v in ev.colliding else 0.0)
        agent_done = np.zeros((N, 1), bool)
        agent_done[[s for s, _ in leaving]] = True
        done = torch.tensor([now >= cfg.episode_s - 1e-6])

        collisions, brakes = session.statistic("safety.collisions"), session.statistic("safety.emergencyBraking")
        travel = sum(ev.arrive_times[v] - self._depart_time.pop(v, ev.arrive_times[v]) for v in ev.arrived)
        stuck_zone = (lane == 0) & on_approach & (x >= cfg.approach_length_m - cfg.stuck_distance_m)
        metrics = np.array((
            now, V, n_next, len(ev.departed), len(ev.arrived), travel,
            collisions - self._stats[0], brakes - self._stats[1], len(ev.teleported),
            merges, failures, int((stuck_zone & (speed < cfg.stuck_speed_mps)).sum()), overflow,
            float(speed.mean()) if V else 0.0, sum(1 for v in ev.colliding if is_av(v)),
        ), np.float32)
        self._stats = (collisions, brakes)
        agent_done = torch.from_numpy(agent_done)
        return TensorDict(
            {
                "agents": TensorDict({
                    "ego": torch.from_numpy(ego),
                    "neighbours": torch.from_numpy(neighbours),
                    "neighbour_mask": torch.from_numpy(neighbour_mask),
                    "mask": torch.from_numpy(mask),
                    "target_gaps": torch.from_numpy(gaps),
                    "reward": torch.from_numpy(reward),
                    "done": agent_done,
                    "terminated": agent_done.clone(),
                }, batch_size=(N,)),
                "done": done,
                "terminated": torch.zeros(1, dtype=torch.bool),
                "truncated": done.clone(),
                "metrics": torch.from_numpy(metrics),
            },
            batch_size=(),
        )
