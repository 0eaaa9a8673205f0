"""What a trained actor does where its action matters: P(merge) and entropy of right-lane AVs by distance to the merge point.

    python experiments/merge_probability.py RUN_OR_CKPT [RUN_OR_CKPT ...] [--seeds 1000 1001] [--overrides ...]
        [--states own keep_lane] [--which chosen|latest|best] [--out table.md]

The action does nothing once an AV is in the continuing lane (its only legal action is keep), so
this script looks at right-lane decisions only (a legal merge request on a lane that must merge),
on held-out seeds, read off the env's own TensorDicts (``("agents","ego")`` = [speed, distance /
the road's approach length, merged flag], the actor's ``("agents","logits")``; the probe of
:mod:`merge_rl.analysis.probes`). Two sources of states:

* ``own``: the policy's own sampled rollouts (what training sees);
* ``keep_lane``: states of a drive in which the AVs never merge (the ``keep_lane`` rule drives,
  the policy is only asked), so queues form at the lane end: states the policy's own rollouts
  rarely reach, which is where a learned "merge before the lane ends" must generalise to.

Per distance band: mean P(merge) (0.5 for the untrained uniform policy, 1.0 for always_merge),
mean entropy in nats (ln 2 = 0.693 for uniform) and the number of decisions; "(R_c)" marks the
bands where the reward's merge term is active (distance <= env.reward.merge_threshold_m).
"""

from __future__ import annotations

import argparse
from pathlib import Path

BANDS_M = (0.0, 25.0, 50.0, 100.0, 200.0, float("inf"))


def main() -> None:
    import torch

    from merge_rl.analysis.probes import STATES, probe, right_lane
    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.training.policy import load_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="run folders or checkpoint files")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    parser.add_argument("--overrides", nargs="*", default=[], help="scenario overrides (default: the default config)")
    parser.add_argument("--states", nargs="+", default=list(STATES), choices=STATES)
    parser.add_argument("--out", default=None, help="also write the table to this markdown file")
    parser.add_argument(
        "--which",
        default="chosen",
        choices=["chosen", "latest", "best"],
        help="checkpoint of a run folder: the one a run hands out (default), the last one or the best-scoring",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    cfg = compose(args.overrides)
    env = MergeEnv(cfg.env)
    d = cfg.env.reward.merge_threshold_m
    bands = list(zip(BANDS_M[:-1], BANDS_M[1:]))
    lines = [
        "| checkpoint | states | right-lane decisions | P(merge) all | "
        + " | ".join(f"{lo:g}-{hi:g} m{' (R_c)' if lo < d else ''}: P / H / n" for lo, hi in bands)
        + " |",
        "|---|---|---|---|" + "---|" * len(bands),
    ]
    for ckpt in args.checkpoints:
        actor = load_policy(ckpt, greedy=False, which=args.which)
        for states in args.states:
            p, h, dist = right_lane(probe(actor, env, args.seeds, states))
            cells = []
            for lo, hi in bands:
                sel = (dist >= lo) & (dist < hi)
                cells.append(f"{p[sel].mean():.3f} / {h[sel].mean():.3f} / {int(sel.sum())}" if sel.any() else "-")
            lines.append(f"| {ckpt} | {states} | {len(p)} | {p.mean():.3f} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    env.close()
    table = "\n".join(lines)
    print("\n" + table)
    if args.out:
        Path(args.out).write_text(table + "\n")


if __name__ == "__main__":
    main()
