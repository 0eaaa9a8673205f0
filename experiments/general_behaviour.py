"""What a policy trained over many roads does on roads it never saw: P(merge) and P(ease off) by lane
and distance to the merge point, per road.

    python experiments/general_behaviour.py CHECKPOINT [--roads 20] [--first-road 500] [--seeds 1000 1001 1002]
                                            [--presets lane_drop lane_drop_3 on_ramp] [--out table.md]

Why: under ``env.av_lane_changes=sumo_merges`` the always_merge rule is lc2013 on every road, so a
policy at lc2013's level may be that rule; this looks at its behaviour. The policy drives its own
sampled rollouts at high demand (:mod:`merge_rl.evaluation.road_suite`'s roads and traffic) and the
probe (:mod:`merge_rl.analysis.probes`) reads its probabilities at every decision of every AV.
always_merge's row would read P(merge) 1 everywhere and P(ease off) 0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from merge_rl.analysis.probes import BEHAVIOUR_BANDS_M, cooperative, probe
from merge_rl.config import AvLaneChanges
from merge_rl.envs import MergeEnv
from merge_rl.evaluation.evaluate import checkpoint_env, policy_env
from merge_rl.evaluation.road_suite import (
    HELD_OUT_FIRST_SEED,
    PRESETS,
    generated_road,
    known_discharge,
    preset_road,
    road_env,
)
from merge_rl.training.checkpoints import resolve_checkpoint
from merge_rl.training.policy import load_policy

DISCHARGES = Path("experiments/results/general/discharge.csv")


def behaviour(data: dict) -> list[float]:
    """P(merge) of the AVs whose merge is legal, per distance band; P(ease off) on ending / continuing lanes."""
    co = cooperative(data)
    ending, legal, dist = data["ending"], data["merge_legal"], data["distance"]
    cells = []
    for lo, hi in BEHAVIOUR_BANDS_M:
        sel = ending & legal & (dist >= lo) & (dist < hi)
        cells.append(float(co["p_merge"][sel].mean()) if sel.any() else float("nan"))
    for sel in (ending, ~ending):
        cells.append(float(co["p_ease"][sel].mean()) if sel.any() else float("nan"))
    return cells


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--roads", type=int, default=20)
    ap.add_argument("--first-road", type=int, default=HELD_OUT_FIRST_SEED)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    ap.add_argument("--presets", nargs="*", default=list(PRESETS))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    path = resolve_checkpoint(args.checkpoint, "chosen")
    actor = load_policy(str(path), greedy=False)
    trained = checkpoint_env(path)
    lane_changes = AvLaneChanges(trained.av_lane_changes).value
    roads = [(p, preset_road(p, lane_changes)) for p in args.presets]
    for seed in range(args.first_road, args.first_road + args.roads):
        roads.append((f"generated_{seed}", generated_road(seed, known_discharge(seed, DISCHARGES), lane_changes)[0]))
    bands = [f"{lo:.0f}-{hi:.0f} m".replace("-inf m", " m+") for lo, hi in BEHAVIOUR_BANDS_M]
    lines = [
        f"{path}, high demand, seeds {args.seeds}, the policy's own sampled rollouts (-: no decision there)",
        "",
        "| road | "
        + " | ".join(f"P(merge) {b} (legal)" for b in bands)
        + " | P(ease off) ending | P(ease off) continuing |",
        "|---|" + "---|" * (len(bands) + 2),
    ]
    for label, overrides in roads:
        env = MergeEnv(policy_env("trained_sampled", "high", road_env(overrides).env, trained))
        try:
            cells = behaviour(probe(actor, env, args.seeds))
        finally:
            env.close()
        lines.append(f"| {label} | " + " | ".join("-" if c != c else f"{c:.3f}" for c in cells) + " |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
