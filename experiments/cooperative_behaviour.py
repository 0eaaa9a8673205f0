"""What a trained cooperative policy does: merge and ease-off probabilities by lane and distance to the merge point.

    python experiments/cooperative_behaviour.py RUN_OR_CKPT [--seeds 1000 1001 1002] [--demand high]
                                                [--which chosen|latest|best] [--out table.md]

Why: a score equal to a rule's can hide a policy that is that rule; this looks at the behaviour.
The policy drives its own sampled rollouts on held-out seeds (``env.actions=cooperative``: keep,
merge, keep and ease off, merge and ease off); at every decision of every AV the probe
(:mod:`merge_rl.analysis.probes`) reads the actor's probabilities (``actor.get_dist``) and the AV's
lane (ending = a lane that must merge: ego's merged flag 0) and distance to its merge point
(the ego's distance feature x the road's approach length). Reported per lane and distance band (the last ending at the road's
approach length): decisions, mean P(merge request) (its lane-change actions; ending lane only),
mean P(ease off) (its ease-off actions), and the mean entropy over the legal actions; for a policy of
``env.actions=cooperative_hold`` also mean P(hold) and the share of ending-lane decisions inside a hold
(the merge masked); its P(merge request) and P(hold) are then over the decisions outside a hold. For a policy trained
with ``env.merge_broadcast_m`` (a 4th ego feature: the merge area's mean speed), a second table:
P(ease off) per lane at least 150 m upstream, by the broadcast speed: whether the policy reads it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

BANDS_M = (0.0, 50.0, 100.0, 150.0, 200.0)  # band edges; the last band ends at the road's approach length
BROADCAST_BANDS_MPS = (0.0, 10.0, 15.0, 20.0, 25.01)  # the merge area's mean speed
UPSTREAM_M = 150.0


def broadcast_table(data) -> str:
    """P(ease off) of the AVs at least :data:`UPSTREAM_M` upstream, per lane and broadcast speed band."""
    lines = [
        f"| lane (>= {UPSTREAM_M:.0f} m upstream) | merge area's mean speed [m/s] | decisions | P(ease off) |",
        "|---|---|---|---|",
    ]
    for ending, lane in ((True, "ending"), (False, "continuing")):
        for lo, hi in zip(BROADCAST_BANDS_MPS[:-1], BROADCAST_BANDS_MPS[1:]):
            sel = (
                (data["ending"] == ending)
                & (data["distance"] >= UPSTREAM_M)
                & (data["broadcast"] >= lo)
                & (data["broadcast"] < hi)
            )
            if int(sel.sum()):
                lines.append(
                    f"| {lane} | {lo:.0f}-{min(hi, 25):.0f} | {int(sel.sum())} | "
                    f"{float(data['p_ease'][sel].mean()):.3f} |"
                )
    return "\n".join(lines)


def table(data) -> str:
    hold = data.get("p_hold") is not None  # env.actions=cooperative_hold: P(hold) and the share held
    extra = " P(hold) | inside a hold |" if hold else ""
    lines = [
        "| lane | distance to the merge point [m] | decisions | P(merge request) | P(ease off) | entropy [nats] |"
        + extra,
        "|---|---|---|---|---|---|" + ("---|---|" if hold else ""),
    ]
    length = data["length_m"]
    edges = [*(b for b in BANDS_M if b < length), length + 0.01]
    for ending, lane in ((True, "ending"), (False, "continuing")):
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (data["ending"] == ending) & (data["distance"] >= lo) & (data["distance"] < hi)
            n = int(sel.sum())
            if n == 0:
                continue
            free = sel & data["merge_legal"] if hold else sel  # with a hold: the decisions outside one
            p_merge = f"{float(data['p_merge'][free].mean()):.3f}" if ending and int(free.sum()) else "-"
            row = (
                f"| {lane} | {lo:.0f}-{min(hi, length):.0f} | {n} | {p_merge} | "
                f"{float(data['p_ease'][sel].mean()):.3f} | {float(data['entropy'][sel].mean()):.3f} |"
            )
            if hold:  # inside a hold: an ending-lane decision whose merge is masked
                row += (
                    f" {float(data['p_hold'][free].mean()):.3f} | {float((~data['merge_legal'][sel]).float().mean()):.2f} |"
                    if ending and int(free.sum())
                    else " - | - |"
                )
            lines.append(row)
    return "\n".join(lines)


def main(argv=None) -> None:
    import dataclasses

    import torch

    from merge_rl.analysis.probes import cooperative, probe
    from merge_rl.envs import MergeEnv
    from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint
    from merge_rl.training.policy import load_policy

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    p.add_argument("--demand", default="high")
    p.add_argument("--which", default="chosen", choices=["chosen", "latest", "best"])
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    path = resolve_checkpoint(a.checkpoint, a.which)
    env_cfg = dataclasses.replace(checkpoint_config(path).env, demand=a.demand, merge_hold_share=0.0)
    env = MergeEnv(env_cfg)
    try:
        data = cooperative(probe(load_policy(path, greedy=False, which=a.which), env, a.seeds))
        text = table(data) + ("" if data["broadcast"] is None else "\n\n" + broadcast_table(data))
    finally:
        env.close()
    head = f"{path}, demand {a.demand}, held-out seeds {a.seeds}, the policy's own sampled rollouts\n\n"
    print(head + text)
    if a.out:
        a.out.write_text(head + text + "\n")


if __name__ == "__main__":
    main()
