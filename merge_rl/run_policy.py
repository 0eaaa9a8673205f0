"""Run one episode of a rule policy on the configured scenario and print its traffic metrics.

``python -m merge_rl.run_policy policy=gap_acceptance env.demand=high seed=3``
"""
from __future__ import annotations

import dataclasses
import json

from merge_rl.cli import app
from merge_rl.config import Config, Control
from merge_rl.envs import MergeEnv
from merge_rl.envs.summary import episode_summary
from merge_rl.policies import RULES, make_rule_policy


def run_policy(cfg: Config) -> dict[str, float]:
    if cfg.policy not in RULES:
        from merge_rl.config import ConfigError

        raise ConfigError(f"policy must be one of {list(RULES)}, got {cfg.policy!r}")
    env_cfg = cfg.env
    if cfg.policy == "lc2013":
        env_cfg = dataclasses.replace(env_cfg, control=Control.lc2013)
    env = MergeEnv(env_cfg, seed=cfg.seed)
    try:
        rollout = env.rollout(10**7, make_rule_policy(cfg.policy, seed=cfg.seed), break_when_any_done=True)
    finally:
        env.close()
    summary = episode_summary(rollout["next", "metrics"], env_cfg.episode_s)
    print(json.dumps({"policy": cfg.policy, "demand": env_cfg.demand, "seed": cfg.seed, **summary}, indent=1))
    return summary


main = app(run_policy)

if __name__ == "__main__":
    main()
