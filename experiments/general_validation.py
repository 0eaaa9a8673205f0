"""When did a run of ``experiment=general`` reach the rules' level? lc2013 on the run's own validation
episodes (``logger.eval_seeds``, each drawing its road from the mix: the same roads and traffic the
checkpoints were scored on), beside each run's validation delay and wall clock.

    python experiments/general_validation.py runs/general_s0 runs/general_s1 [--out experiments/results/general/validation.json]
                                             [--rules always_merge zipper]

The run's validation is the team return's checkpoint score (``logger.best_by=validation``); its mean
delay over those episodes is ``scalars/validation_mean_delay_s.csv``. Time to the rules' level is the
run's ``wall_s`` at the first validation at or under lc2013's mean delay there. ``--rules`` adds other
rules on the same episodes, in the first run's env (its lane changes, its action set).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from merge_rl.analysis.runs import checkpoints, scalar
from merge_rl.evaluation.evaluate import Job, policy_env, run_job
from merge_rl.training.checkpoints import checkpoint_config


def rule_validation(run: Path, rule: str = "lc2013") -> dict[int, float]:
    """``rule``'s mean delay on each validation seed of ``run``'s config."""
    saved = checkpoints(run)
    if not saved:
        raise SystemExit(f"{run} has no checkpoint yet")
    cfg = checkpoint_config(saved[-1][1])
    env = policy_env(rule, cfg.env.demand, cfg.env)
    return {s: run_job(Job(rule, cfg.env.demand, s, 1, env))[0][0]["mean_delay_s"] for s in cfg.logger.eval_seeds}


def time_to_level(run: Path, level: float) -> dict:
    delays = dict(scalar(run, "validation_mean_delay_s"))
    wall = dict(scalar(run, "wall_s"))
    first = next((step for step in sorted(delays) if delays[step] <= level), None)
    best = min(delays.items(), key=lambda kv: kv[1]) if delays else (None, None)
    return {
        "validations": len(delays),
        "latest_step": max(delays) if delays else None,
        "best_step": best[0],
        "best_delay_s": best[1],
        "first_step_at_level": first,
        "wall_s_at_level": wall.get(first) if first is not None else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/general/validation.json"))
    ap.add_argument("--rules", nargs="*", default=[], help="more rules on the same episodes")
    args = ap.parse_args(argv)
    ref = rule_validation(args.runs[0])
    level = statistics.fmean(ref.values())
    out = {"lc2013_by_seed": ref, "lc2013_mean_delay_s": level, "runs": {}}
    for name in args.rules:
        by_seed = rule_validation(args.runs[0], name)
        out[f"{name}_by_seed"], out[f"{name}_mean_delay_s"] = by_seed, statistics.fmean(by_seed.values())
    for run in args.runs:
        out["runs"][str(run)] = time_to_level(run, level)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
