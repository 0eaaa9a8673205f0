"""One episode's traffic metrics from the env's per-step ``"metrics"`` vectors (:data:`METRICS`):
what training logs per batch and evaluation per episode (with intervals over episodes:
:func:`merge_rl.evaluation.summary.aggregate`)."""

from __future__ import annotations

import torch

from merge_rl.envs.merge_env import METRICS, metrics_dict

SUMMARY_KEYS = (
    # merged / (merged + failed + standing at the stop line + waiting to enter a merging lane, at the end);
    # a vehicle that never gets onto the road it must merge into is not merged
    "merge_success_rate",
    "collisions_per_1000_veh",
    "emergency_brakes_per_1000_veh",
    "mean_speed_mps",  # vehicle-weighted over the episode
    "throughput_vph",  # vehicles reaching the end of the road per hour
    "mean_travel_time_s",  # of the vehicles that arrived
    # time loss + insertion delay per vehicle due by the horizon, those still on the road or waiting
    # to be inserted with their delay so far (travel time counts only arrivals: it flatters a jam)
    "mean_delay_s",
    "teleports",
    "stuck_at_end",
    "overflow",
    "vehicles_departed",
    "vehicles_arrived",
    "collisions",  # counts behind the per-1000 rates
    "emergency_brakes",
    "lane_collisions",  # the collisions by where SUMO saw them: on a lane, inside a junction
    "junction_collisions",
    "waiting_to_merge_at_end",  # vehicles due on a merging entry lane but never inserted, at the end
)
HEADLINE_KEYS = SUMMARY_KEYS[:7]  # the headline metrics and the delay, in table order


def episode_summary(metrics: torch.Tensor, episode_s: float) -> dict[str, float]:
    """Summarise one episode; ``metrics`` is ``[T, len(METRICS)]`` (the ``("next","metrics")`` rows)."""
    assert metrics.shape[-1] >= len(METRICS), metrics.shape
    m = {k: v.double() for k, v in metrics_dict(metrics).items()}
    departed = m["departed"].sum().item()
    arrived = m["arrived"].sum().item()
    merged, failed = m["merges"].sum().item(), m["merge_failures"].sum().item()
    stuck = m["stuck"][-1].item() if len(m["stuck"]) else 0.0
    waiting = m["waiting_to_merge"][-1].item() if len(m["waiting_to_merge"]) else 0.0
    veh = m["vehicles"].sum().item()
    per_1000 = 1000.0 / max(departed, 1.0)
    return {
        "merge_success_rate": merged / max(merged + failed + stuck + waiting, 1.0),
        "collisions_per_1000_veh": m["collisions"].sum().item() * per_1000,
        "emergency_brakes_per_1000_veh": m["emergency_brakes"].sum().item() * per_1000,
        "mean_speed_mps": (m["mean_speed"] * m["vehicles"]).sum().item() / max(veh, 1.0),
        "throughput_vph": arrived * 3600.0 / episode_s,
        "mean_travel_time_s": m["travel_time_sum"].sum().item() / max(arrived, 1.0),
        "mean_delay_s": m["delay"].sum().item() / max(m["due"].sum().item(), 1.0),
        "teleports": m["teleports"].sum().item(),
        "stuck_at_end": stuck,
        "overflow": m["overflow"].sum().item(),
        "vehicles_departed": departed,
        "vehicles_arrived": arrived,
        "collisions": m["collisions"].sum().item(),
        "emergency_brakes": m["emergency_brakes"].sum().item(),
        "lane_collisions": m["lane_collisions"].sum().item(),
        "junction_collisions": m["junction_collisions"].sum().item(),
        "waiting_to_merge_at_end": waiting,
    }
