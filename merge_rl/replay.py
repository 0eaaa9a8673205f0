"""Watch a policy drive in sumo-gui (needs a display).

    python -m merge_rl.replay checkpoint=runs/2026-01-01_12-00-00          # the trained policy
    python -m merge_rl.replay policies=[lc2013] demand=[high] seeds=[1003]

Same config as :mod:`merge_rl.evaluate` (``conf/evaluate.yaml``): it replays the first of
``policies`` on each of ``demand`` x ``seeds`` (``episodes`` each), in the env that policy is
evaluated in, through the TraCI backend (``env.backend=traci``) with sumo-gui started and
running (``--start``); the GUI's delay slider sets the pace. Each episode's metrics are printed.
Closing the window ends the replay. Without a display (``DISPLAY`` / ``WAYLAND_DISPLAY`` unset on
Linux) it prints one line and exits with status 2 before anything starts.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys

from merge_rl.config import Backend, EvalConfig
from merge_rl.envs.sumo_session import SumoError
from merge_rl.cli import app
from merge_rl.evaluate import checkpoint_env, checkpoint_path, make_policy, policy_env


def has_display() -> bool:
    if not sys.platform.startswith("linux"):
        return True  # macOS / Windows: sumo-gui needs no X display variable
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def replay(cfg: EvalConfig) -> None:
    if not has_display():
        print("merge_rl: error: replay opens sumo-gui and needs a display (DISPLAY is unset); run it on a desktop, "
              "or use `python -m merge_rl.evaluate` for scores and a time-space diagram", file=sys.stderr)
        sys.exit(2)
    import torch

    from merge_rl.envs import MergeEnv
    from merge_rl.envs.summary import episode_summary

    name = cfg.policies[0]
    ckpt = trained_env = None
    if name == "trained":
        ckpt = checkpoint_path(cfg)
        trained_env = checkpoint_env(ckpt)
    gui_args = ["--start"]
    for demand in cfg.demand:
        for seed in cfg.seeds:
            env_cfg = policy_env(name, demand, cfg.env, trained_env)
            env_cfg = dataclasses.replace(env_cfg, backend=Backend.traci,
                                          sumo_extra_args=[*env_cfg.sumo_extra_args, *gui_args])
            env = MergeEnv(env_cfg)
            env.gui = True  # read by MergeEnv when it starts SUMO
            policy = make_policy(name, seed, None if ckpt is None else str(ckpt))
            try:
                env.set_seed(seed)
                for episode in range(cfg.episodes):
                    with torch.no_grad():
                        r = env.rollout(10**7, policy, break_when_any_done=True)
                    summary = episode_summary(r["next", "metrics"], env_cfg.episode_s)
                    print(json.dumps({"policy": name, "demand": demand, "seed": seed, "episode": episode,
                                      **{k: round(v, 3) for k, v in summary.items()}}))
            except SumoError:
                print("sumo-gui closed: replay ended")
                return
            finally:
                env.close()


main = app(replay, config_name="evaluate")

if __name__ == "__main__":
    main()
