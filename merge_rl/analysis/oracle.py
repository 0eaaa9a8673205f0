"""The oracle metering rule: zipper merges (or SUMO's LC2013's) plus easing off upstream while the
merge area is slow, read from SUMO's whole state every decision (libsumo, the env's own simulation
in this process), and the episodes it or a rule drives through the evaluation's env and metrics.
``experiments/oracle_metering.py`` sweeps it; ``benchmarks/headroom.py`` tunes it per cell."""

from __future__ import annotations

import dataclasses
import statistics

import libsumo
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.envs import MergeEnv
from merge_rl.envs.observation import MERGE_AREA_DOWNSTREAM_M
from merge_rl.envs.summary import episode_summary
from merge_rl.evaluation.evaluate import make_jobs, run_job
from merge_rl.observation_registry import ADJACENT_LEADER, EGO_DISTANCE, EGO_MERGED, EGO_SPEED, NB_DLANE, NB_DX
from merge_rl.policies.rules import COOPERATIVE, MOVE_OVER, act
from merge_rl.scenario.road import Road

AREAS = ("first", "last", "each")  # which merge points' areas trigger the easing off (OracleMeter)


class OracleMeter(nn.Module):
    """Zipper merges plus easing off upstream while the merge area is slow (global SUMO state)."""

    def __init__(
        self,
        zipper_m: float,
        from_m: float,
        trigger_mps: float,
        lanes: str,
        window_m: float,
        road: Road,
        hold_mps: float = 0.0,
        speed_limit_mps: float = 25.0,
        move_over_m: float = 0.0,
        move_over_gap_m: float = 10.0,
        neighbour_range_m: float = 100.0,
        areas: str = "first",
    ) -> None:
        super().__init__()
        if lanes not in ("both", "ending"):
            raise ValueError(f"lanes must be 'both' or 'ending', got {lanes!r}")
        if areas not in AREAS:
            raise ValueError(f"areas must be one of {AREAS}, got {areas!r}")
        length = road.approach_length_m  # ego feature 1's normaliser
        self.zipper, self.upstream = zipper_m / length, from_m / length
        self.trigger_mps, self.lanes, self.window_m, self.road = trigger_mps, lanes, window_m, road
        self.hold = hold_mps / speed_limit_mps  # ego feature 0: speed / speed limit
        self.move_over = move_over_m / length  # 0: never
        self.move_over_gap = move_over_gap_m / neighbour_range_m  # neighbour feature 0: bumper gap / range
        self.areas, self.from_m = areas, from_m
        points = {"first": road.merge_points[:1], "last": road.merge_points[-1:], "each": road.merge_points}[areas]
        self.merge_areas = [(m, *self._area(m, window_m)) for m in points]  # (merge point, lo, hi, lanes)
        self.lo, self.hi, self.area_lanes = self._area(road.merge_points[0], window_m)
        self._env = None

    def _area(self, merge: float, window_m: float) -> tuple[float, float, list[str]]:
        lo, hi = merge - window_m, merge + MERGE_AREA_DOWNSTREAM_M
        # the lanes whose s range meets the merge area, upstream first; SUMO's 0.1 m stand-ins for
        # zero-length connections (length 0 here) are left out: a front is on one for a step at most
        lanes = [
            lane.id
            for lane in sorted(self.road.lanes.values(), key=lambda x: (x.s0, x.index))
            if lane.length > 0 and lane.s0 <= hi and lane.s0 + lane.length >= lo
        ]
        return lo, hi, lanes

    def bind(self, env: MergeEnv) -> None:
        """The env whose AVs the rule drives: its slots and route coordinates (``areas`` last / each)."""
        self._env = env

    def merge_area_speed(self, area: tuple | None = None) -> float | None:
        """Mean speed [m/s] of the vehicles near the first merge point (or ``area``, one of
        ``merge_areas``); ``None`` when there are none."""
        lo, hi, lanes = (self.lo, self.hi, self.area_lanes) if area is None else area[1:]
        s = self.road.s
        speeds = [
            libsumo.vehicle.getSpeed(v)
            for lane in lanes
            for v in libsumo.lane.getLastStepVehicleIDs(lane)
            if lo <= s(lane, libsumo.vehicle.getLanePosition(v)) <= hi
        ]
        return statistics.fmean(speeds) if speeds else None

    def slot_positions(self, n: int) -> torch.Tensor:
        """The route coordinate ``s`` [m] of each slot's AV at the last step (NaN: an empty slot)."""
        if self._env is None:
            raise RuntimeError("OracleMeter(areas='last' | 'each') reads the AVs' positions: bind(env) first")
        out = torch.full((n,), float("nan"), dtype=torch.float64)
        road = self._env.episode.road
        for slot, vid in self._env.slots.occupied():
            row = road.index.get(vid)
            if row is not None:
                out[slot] = float(road.x[row])
        return out

    def upstream_of_slow(self, n: int) -> torch.Tensor:
        """[n] bool: the AVs at least ``from_m`` upstream of a merge point whose area is slower than the
        trigger (``areas`` last / each; first: at least ``from_m`` from their own merge point)."""
        s = None
        out = torch.zeros(n, dtype=torch.bool)
        for area in self.merge_areas:
            speed = self.merge_area_speed(area)
            if speed is not None and speed < self.trigger_mps:
                s = self.slot_positions(n) if s is None else s
                out |= s <= area[0] - self.from_m  # NaN (empty slot): False
        return out

    def forward(
        self, ego: torch.Tensor, neighbours: torch.Tensor, neighbour_mask: torch.Tensor, action_mask: torch.Tensor
    ) -> torch.Tensor:
        ending = ego[..., EGO_MERGED] < 0.5  # not in a continuing lane (merged) yet
        merge = ending & (ego[..., EGO_DISTANCE] <= self.zipper)  # distance to the merge / approach length
        # the move-over courtesy (the courtesy rule's trigger): a continuing-lane AV near the merge with a
        # merger just ahead in the adjacent lane leaves the lane it comes into, where the road has a lane
        # to move to (the env makes the move over legal there only)
        lead = neighbours[..., ADJACENT_LEADER, :]
        alongside = (
            neighbour_mask[..., ADJACENT_LEADER] & (lead[..., NB_DX] >= 0) & (lead[..., NB_DX] <= self.move_over_gap)
        )
        move = (
            ~ending
            & alongside
            & (lead[..., NB_DLANE] != 0)
            & (ego[..., EGO_DISTANCE] <= self.move_over)
            & action_mask[..., MOVE_OVER]
        )
        move &= self.move_over > 0
        if self.areas == "first":
            speed = self.merge_area_speed()
            slow = speed is not None and speed < self.trigger_mps
            upstream = (ego[..., EGO_DISTANCE] >= self.upstream) & slow
        else:
            upstream = self.upstream_of_slow(ego.shape[0])
        ease = upstream & (ending if self.lanes == "ending" else torch.ones_like(ending))
        ease &= ego[..., EGO_SPEED] > self.hold
        return act(COOPERATIVE, merge | move, ease)  # keep, change lane, keep + ease off, or both


def oracle_module(oracle: OracleMeter) -> TensorDictModule:
    """The oracle as a policy of the env's TensorDict."""
    keys = [("agents", k) for k in ("ego", "neighbours", "neighbour_mask", "action_mask")]
    return TensorDictModule(oracle, in_keys=keys, out_keys=[("agents", "action")])


def episode_rows(cfg, module: TensorDictModule | None) -> list[dict]:
    """Every job's episode rows: the jobs' own policies (rules) or ``module`` in their env."""
    rows = []
    for job in make_jobs(cfg):
        if module is None:
            rows += run_job(dataclasses.replace(job, record=False))[0]
            continue
        env = MergeEnv(job.env)
        if isinstance(module.module, OracleMeter):
            module.module.bind(env)
        try:
            env.set_seed(job.seed)
            with torch.no_grad():
                r = env.rollout(10**7, module, break_when_any_done=True)
            rows.append(
                {"demand": job.demand, "seed": job.seed, **episode_summary(r["next", "metrics"], job.env.episode_s)}
            )
        finally:
            env.close()
    return rows


def summarise(rows: list[dict], demand: list[str]) -> dict:
    """Per demand level: episodes, mean delay and throughput, collisions and emergency brakes in all."""
    out = {}
    for level in demand:
        rs = [r for r in rows if r["demand"] == level]
        out[level] = {
            "n": len(rs),
            "mean_delay_s": statistics.fmean(r["mean_delay_s"] for r in rs),
            "throughput_vph": statistics.fmean(r["throughput_vph"] for r in rs),
            "collisions": sum(r["collisions"] for r in rs),
            "emergency_brakes": sum(r["emergency_brakes"] for r in rs),
        }
    return out
