"""No speed command near or inside a junction whose link has foes (``env.junction_guard_s``).

SUMO schedules a junction's foes by each vehicle's own approach; an AV eased off by the env after a
foe on a minor link has timed its entry behind it is still in the junction when that foe comes. The
network in ``tests/data/crossing_ramp/`` has a ramp that meets a three-lane motorway at a junction
of radius 0 across every lane (a minor link that yields to all three): there, ``courtesy`` eases an
AV off on the left lane as it reaches the junction, a ramp AV waiting at the stop line goes, and SUMO
counts a junction collision. With the guard the ease-off is refused there (masked, and ignored if
sent) and the same episode has none."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from merge_rl.envs import MergeEnv
from merge_rl.envs.merge_env import guarded_near_junction, metrics_dict
from merge_rl.evaluation.evaluate import compose_eval, make_policy, policy_env
from merge_rl.scenario.network import build_plain

DATA = Path(__file__).parents[1] / "data" / "crossing_ramp"


def _crossing_ramp_episode(guard_s: float) -> tuple[float, float, int]:
    net = build_plain({k: (DATA / f"ramp.{k}.xml").read_text() for k in ("nod", "edg", "con")}, "crossing_ramp")
    cfg = compose_eval(
        [
            f"road.net_file={net}",
            "road.routes=[[motorway,downstream],[ramp_wide,ramp,downstream]]",
            "scenario=cooperative",
            "env.speed_limit_mps=21.6",
            "env.max_agents=64",
            "env.episode_s=120",
            "demand=[high]",
            "env.demand_levels_vph.high=5305.2",
            f"env.junction_guard_s={guard_s}",
        ]
    )
    env_cfg = policy_env("courtesy", "high", cfg.env)
    policy = make_policy("courtesy", 1001, None, env_cfg, cfg.rules)
    env = MergeEnv(env_cfg)
    refused = 0
    try:
        env.set_seed(1001)
        with torch.no_grad():
            r = env.rollout(10**6, policy, break_when_any_done=True)
        mask, action = r["agents", "action_mask"], r["agents", "action"]
        refused = int((~mask.gather(-1, action.unsqueeze(-1)).squeeze(-1) & r["agents", "mask"]).sum())
        m = metrics_dict(r["next", "metrics"])
        return m["collisions"].sum().item(), m["junction_collisions"].sum().item(), refused
    finally:
        env.close()


def test_easing_off_at_a_junction_with_foes_collides_and_the_guard_prevents_it():
    collisions, junction, _ = _crossing_ramp_episode(guard_s=0.0)
    assert collisions == 1 and junction == 1  # SUMO's junction model, fooled by the speed command
    collisions, junction, refused = _crossing_ramp_episode(guard_s=3.0)
    assert collisions == 0 and junction == 0
    assert refused > 0  # courtesy asked to ease off there; the mask said no and the env did not


def test_guarded_within_the_guard_time_and_inside_the_junction():
    class Road:
        x = np.array([0.0, 50.0, 95.0, 105.0, 130.0, 95.0])
        speed = np.array([20.0, 20.0, 1.0, 10.0, 10.0, 20.0])
        junction_s = np.array([100.0, 100.0, 100.0, 100.0, 100.0, np.inf])
        junction_end_s = np.array([120.0, 120.0, 120.0, 120.0, 120.0, np.inf])

    rows = np.arange(6)
    # 100 m at 20 m/s: 5 s away; 50 m: 2.5 s; 5 m at 1 m/s: within 10 m; inside; past it; no junction ahead
    assert guarded_near_junction(Road, rows, 3.0).tolist() == [False, True, True, True, False, False]
