"""What a sampled policy's small deviations from always-merge cost: always_merge with random holds on the
merging lane and random ease-offs, on a preset's tuning seeds (never the held-out ones), the same traffic
for each variant, under ``env.av_lane_changes=sumo_merges`` (or ``--lane-changes``).

    python experiments/sampling_noise.py [--roads lane_drop on_ramp] [--seeds 900 ... 907] [--lane-changes sumo_merges]
                                         [--out experiments/results/general_merges/sampling_noise.md]

A variant holds a merging-lane AV with p ``hold`` per decision (a merge not allowed at that decision) and
eases off with p ``ease_merging`` on a merging lane and ``ease_continuing`` on any other; the rates of the
first three are those of a policy near experiment=general's earlier prior (``[0, 3, -4, -4]``: hold 0.047,
ease-off 0.018 on continuing lanes, after training 0.04 and 0.014). ``courtesy`` (the rule that eases off
for a merging car beside) is run beside them. Each row: the mean delay and the paired difference to
always_merge over the seeds (mean and standard deviation).
"""

from __future__ import annotations

import argparse
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import torch
from torch import nn

from merge_rl.evaluation.road_suite import Case, preset_road, run_case
from merge_rl.policies.registry import register
from merge_rl.policies.rules import BOTH_SETS, EGO, _module, _unmerged, act

#: name -> (hold, ease_merging, ease_continuing), per decision
VARIANTS = {
    "hold_0.04": (0.04, 0.0, 0.0),
    "hold_0.10": (0.10, 0.0, 0.0),
    "ease_0.014": (0.0, 0.001, 0.014),
    "ease_0.05": (0.0, 0.0, 0.05),
    "hold_0.04_ease_0.014": (0.04, 0.001, 0.014),
}
RULES = ("always_merge", "lc2013", "courtesy")


class NoisyMerge(nn.Module):
    """always_merge with random holds and ease-offs (a seeded generator: the same draws for a seed)."""

    def __init__(self, hold: float, ease_merging: float, ease_continuing: float, seed: int) -> None:
        super().__init__()
        self.hold, self.ease_merging, self.ease_continuing = hold, ease_merging, ease_continuing
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        unmerged = _unmerged(ego)
        held = torch.rand(unmerged.shape, generator=self.generator) < self.hold
        p_ease = torch.where(unmerged, self.ease_merging, self.ease_continuing)
        ease = torch.rand(unmerged.shape, generator=self.generator) < p_ease
        return act(BOTH_SETS, unmerged & ~held, ease)


def _register() -> None:
    for name, rates in VARIANTS.items():
        register(name, lambda params, env, seed, rates=rates: _module(NoisyMerge(*rates, seed), EGO))


def _run(case: Case) -> dict:
    _register()  # a worker process registers the variants itself
    return run_case(case)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--roads", nargs="*", default=["lane_drop", "on_ramp"])
    p.add_argument("--seeds", nargs="*", type=int, default=list(range(900, 908)))
    p.add_argument("--lane-changes", default="sumo_merges", help="env.av_lane_changes of every control")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("experiments/results/general_merges/sampling_noise.md"))
    a = p.parse_args(argv)
    policies = [*RULES, *VARIANTS]
    cases = [
        Case(road, "preset", preset_road(road, a.lane_changes), policy, seed, 0.0)
        for road in a.roads
        for policy in policies
        for seed in a.seeds
    ]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(_run, cases))
    errors = [r for r in rows if r["error"]]
    if errors:
        raise SystemExit(f"{len(errors)} episodes raised, e.g. {errors[0]}")
    lines = [
        f"Seeds {a.seeds[0]}-{a.seeds[-1]}, high demand, `env.av_lane_changes={a.lane_changes}`; "
        "the paired difference to always_merge, mean (sd) over the seeds.",
        "",
        "| road | control | hold | ease-off merging / continuing | mean delay [s] | vs always_merge [s] | collisions |",
        "|---|---|---|---|---|---|---|",
    ]
    for road in a.roads:
        delay = {(r["policy"], r["seed"]): float(r["mean_delay_s"]) for r in rows if r["road"] == road}
        base = {s: delay["always_merge", s] for s in a.seeds}
        for policy in policies:
            d = [delay[policy, s] for s in a.seeds]
            diff = [x - base[s] for x, s in zip(d, a.seeds)]
            hold, em, ec = VARIANTS.get(policy, ("", "", ""))
            ease = f"{em} / {ec}" if policy in VARIANTS else ""
            collisions = sum(int(r["collisions"] or 0) for r in rows if r["road"] == road and r["policy"] == policy)
            lines.append(
                f"| `{road}` | {policy} | {hold} | {ease} | {statistics.fmean(d):.2f} | "
                f"{statistics.fmean(diff):+.2f} ({statistics.stdev(diff):.2f}) | {collisions} |"
            )
    text = "\n".join(lines) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
