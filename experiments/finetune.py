"""Fine-tuning the general policy on a road it never saw against training from scratch on it: steps to
the rules' level (lc2013's mean delay on the runs' own validation episodes).

    python experiments/finetune.py [--road 513] [--init pretrained/general] [--frames 20480] [--seed 0]
                                   [--out experiments/results/general/finetune]

Both runs are ``experiment=general`` on the one road (``env.mix.roads=[]``; a held-out generated road
at 1.2x its measured discharge), the same seed, budget and validation seeds; one starts from
``--init``'s weights (``init=``), the other from the experiment's prior. Written: each run's folder
and ``finetune.json`` (lc2013 per validation seed, always_merge and ``--init`` with no training on the
same episodes, each run's validation delays by step, the first step at or under lc2013's level).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from merge_rl import compose, train
from merge_rl.analysis.runs import scalar
from merge_rl.evaluation.evaluate import Job, checkpoint_env, policy_env, run_job
from merge_rl.evaluation.road_suite import HELD_OUT_FIRST_SEED, HIGH_FACTOR, known_discharge
from merge_rl.evaluation.safety import road_overrides
from merge_rl.training.checkpoints import resolve_checkpoint


def road_training_overrides(road: int, discharge: float) -> list[str]:
    over = [o for o in road_overrides(road, "cooperative") if not o.startswith(("scenario=", "env.max_agents"))]
    return [*over, "env.mix.roads=[]", "env.demand=high", f"env.demand_levels_vph.high={HIGH_FACTOR * discharge}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--road", type=int, default=513)
    ap.add_argument("--init", default="pretrained/general")
    ap.add_argument("--frames", type=int, default=20480)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/general/finetune"))
    args = ap.parse_args(argv)
    if args.road < HELD_OUT_FIRST_SEED:
        ap.error(f"--road must be a held-out road (>= {HELD_OUT_FIRST_SEED})")
    args.out.mkdir(parents=True, exist_ok=True)
    discharge = known_discharge(args.road, args.out.parent / "discharge.csv")
    base = ["experiment=general", *road_training_overrides(args.road, discharge), f"seed={args.seed}"]
    base += [f"collector.total_frames={args.frames}", "logger.checkpoint_every=2"]
    cfg = compose(base)
    env = policy_env("lc2013", cfg.env.demand, cfg.env)
    lc2013 = {s: run_job(Job("lc2013", cfg.env.demand, s, 1, env))[0][0]["mean_delay_s"] for s in cfg.logger.eval_seeds}
    level = statistics.fmean(lc2013.values())
    print(
        f"road {args.road}: discharge {discharge:.0f} veh/h, lc2013 {level:.2f} s on the validation seeds", flush=True
    )
    out = {"road": args.road, "discharge_vph": discharge, "lc2013_by_seed": lc2013, "lc2013_mean_delay_s": level}
    # beside it, on the same episodes: the experiment's prior's rule and the --init policy with no training
    env = policy_env("always_merge", cfg.env.demand, cfg.env)
    seeds = cfg.logger.eval_seeds
    out["always_merge_mean_delay_s"] = statistics.fmean(
        run_job(Job("always_merge", cfg.env.demand, s, 1, env))[0][0]["mean_delay_s"] for s in seeds
    )
    init = resolve_checkpoint(args.init, "chosen")
    env = policy_env("trained_sampled", cfg.env.demand, cfg.env, checkpoint_env(init))
    out["zero_shot_mean_delay_s"] = statistics.fmean(
        run_job(Job("trained_sampled", cfg.env.demand, s, 1, env, str(init)))[0][0]["mean_delay_s"] for s in seeds
    )
    for name, extra in (("finetuned", [f"init={args.init}"]), ("scratch", [])):
        run_dir = args.out / name
        if not (run_dir / "scalars" / "validation_mean_delay_s.csv").is_file():
            train([*base, *extra, f"run_dir={run_dir}"])
        delays = scalar(run_dir, "validation_mean_delay_s")
        first = next((step for step, d in delays if d <= level), None)
        out[name] = {"validation_mean_delay_s": delays, "first_step_at_level": first}
        print(f"{name}: {delays} -> at lc2013's level from step {first}", flush=True)
    (args.out / "finetune.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
