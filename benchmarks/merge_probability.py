"""What a trained actor does where its action matters: P(merge) of right-lane AVs by distance to the merge point.

    python benchmarks/merge_probability.py RUN_OR_CKPT [RUN_OR_CKPT ...] [--seeds 1000 1001] [--overrides ...]

The training log's entropy averages over every active agent, but the action does nothing once an
AV is in the continuing lane, and most agent-steps are such. This script rolls each policy out
(sampling, as in training) on held-out seeds and reports, per checkpoint, the share of agent-steps
that are right-lane decisions, the mean P(merge) there (0.5 for the untrained uniform policy, 1.0
for always_merge) in bands of distance to the merge point, and whether the reward's merge term
R_c is active there (distance <= env.reward.merge_threshold_m, marked "(R_c)"). Everything is
read off the env's own TensorDicts: ``("agents","ego")`` = [speed, distance / approach length,
merged flag] and the actor's ``("agents","logits")``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable without installing the package

BANDS_M = (0.0, 25.0, 50.0, 100.0, 200.0, float("inf"))


def main() -> None:
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from merge_rl.config import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.policy_io import load_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="run folders or checkpoint files")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    parser.add_argument("--overrides", nargs="*", default=[], help="scenario overrides (default: the default config)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    cfg = compose(args.overrides)
    env = MergeEnv(cfg.env)
    length, d = cfg.env.approach_length_m, cfg.env.reward.merge_threshold_m
    bands = list(zip(BANDS_M[:-1], BANDS_M[1:]))
    print("| checkpoint | right-lane share of agent-steps | P(merge) right lane | "
          + " | ".join(f"{lo:g}-{hi:g} m{' (R_c)' if lo < d else ''}" for lo, hi in bands) + " | P(merge) merged |")
    print("|---|---|---|" + "---|" * (len(bands) + 1))
    for ckpt in args.checkpoints:
        actor = load_policy(ckpt, greedy=False)
        p_all, dist_all, merged_all = [], [], []
        for seed in args.seeds:
            env.set_seed(seed)
            torch.manual_seed(seed)
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                r = env.rollout(10_000, actor, break_when_any_done=True)
            mask = r["agents", "mask"]
            ego = r["agents", "ego"][mask]
            p_all.append(torch.softmax(r["agents", "logits"][mask], -1)[:, 1])
            dist_all.append(ego[:, 1] * length)
            merged_all.append(ego[:, 2] > 0.5)
        p, dist, merged = torch.cat(p_all), torch.cat(dist_all), torch.cat(merged_all)
        right = ~merged
        cells = []
        for lo, hi in bands:
            sel = right & (dist >= lo) & (dist < hi)
            cells.append(f"{p[sel].mean():.3f} (n={int(sel.sum())})" if sel.any() else "-")
        print(f"| {ckpt} | {right.float().mean():.3f} | {p[right].mean():.3f} | " + " | ".join(cells)
              + f" | {p[merged].mean():.3f} |")
    env.close()


if __name__ == "__main__":
    main()
