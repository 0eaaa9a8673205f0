"""Watch a policy drive: in sumo-gui (needs a display), or as a GIF written without one.

    python -m merge_rl.replay checkpoint=runs/2026-01-01_12-00-00          # the trained policy
    python -m merge_rl.replay policies=[lc2013] demand=[high] seeds=[1003] speed=4
    python -m merge_rl.replay gif=merge.gif policies=[trained,gap_acceptance] demand=[high] \\
        seeds=[1003] env.episode_s=60 speed=3                              # headless, side by side

Same config as :mod:`merge_rl.evaluate` (``conf/evaluate.yaml``), in the env each policy is
evaluated in.

sumo-gui: the first of ``policies`` on each of ``demand`` x ``seeds`` (``episodes`` each), through
the TraCI backend, started and running at ``speed`` simulated seconds per wall-clock second
(``--delay`` = 1000 x ``env.step_length_s`` / ``speed`` ms per SUMO step; the GUI's delay slider
still changes it), the view on the merge zone (the last 200 m of the approach and 100 m after the
lane end), AVs red and human-driven vehicles grey. Each episode's metrics are printed. At the end
sumo-gui closes itself (``--quit-on-end``: no "close all open files?" dialog); closing its window
ends the replay. Without a display (``DISPLAY`` / ``WAYLAND_DISPLAY`` unset on Linux) it prints
one line and exits with status 2 before anything starts.

``gif=PATH``: one episode of each of ``policies`` on the first of ``demand`` and of ``seeds`` (the
same traffic for all), recorded with libsumo and drawn by :func:`merge_rl.evaluation.animation.merge_animation`
around the merge point, one panel per policy, at ``speed``; no display is needed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

import torch

from merge_rl.cli import app
from merge_rl.config import TRAINED_POLICIES, Backend, EnvConfig, EvalConfig
from merge_rl.envs import MergeEnv
from merge_rl.envs.summary import episode_summary
from merge_rl.envs.sumo_session import SumoError
from merge_rl.evaluation.animation import merge_animation
from merge_rl.evaluation.evaluate import Job, checkpoint_env, checkpoint_path, make_policy, policy_env, run_job
from merge_rl.scenario import is_av

AV_RGBA = (214, 39, 40, 255)  # red (the generated demand's vTypes are red and grey too)
HDV_RGBA = (150, 150, 150, 255)  # grey
VIEW_BEFORE_M, VIEW_AFTER_M = 200.0, 100.0  # the merge zone shown: before and after the lane end [m]


def has_display() -> bool:
    if not sys.platform.startswith("linux"):
        return True  # macOS / Windows: sumo-gui needs no X display variable
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view_range(env: EnvConfig) -> tuple[float, float]:
    """The stretch of road around the (first) merge point that the replay shows, in the route coordinate [m]."""
    road = env.road_model
    merge = road.merge_points[0]
    return max(0.0, merge - VIEW_BEFORE_M), min(road.length_m, merge + VIEW_AFTER_M)


def gui_args(env: EnvConfig, speed: float, settings: Path) -> list[str]:
    """sumo-gui's options for a replay at ``speed`` (writes its view settings to ``settings``)."""
    delay_ms = 1000.0 * env.step_length_s / speed
    settings.write_text(f'<viewsettings>\n  <delay value="{delay_ms:g}"/>\n</viewsettings>\n')
    return [
        "--start",
        "--quit-on-end",
        "--delay",
        f"{delay_ms:g}",
        "--gui-settings-file",
        str(settings),
        "--window-size",
        "1600,500",
    ]


class _GuiView:
    """``env.rollout`` callback: points the view at the merge zone once and colours each new
    vehicle by kind (also for a custom ``env.route_file`` whose types carry other colours)."""

    def __init__(self, env_cfg: EnvConfig) -> None:
        road = env_cfg.road_model
        x, y = road.merge_xy  # the network's coordinates of the first merge point
        self.box = (x - VIEW_BEFORE_M, y - 12.0, x + VIEW_AFTER_M, y + 12.0)
        self.coloured: set[str] = set()
        self.placed = False

    def __call__(self, env, tensordict=None) -> None:
        api = env.session.api
        if not self.placed:
            api.gui.setBoundary("View #0", *self.box)
            self.placed = True
        for vid in set(env.session.vehicles()) - self.coloured:
            api.vehicle.setColor(vid, AV_RGBA if is_av(vid) else HDV_RGBA)
            self.coloured.add(vid)


def replay(cfg: EvalConfig) -> None:
    if cfg.gif is not None:
        write_gif(cfg)
        return
    if not has_display():
        print(
            "merge_rl: error: replay opens sumo-gui and needs a display (DISPLAY is unset); run it on a desktop, "
            "use gif=out.gif for a headless animation, or `python -m merge_rl.evaluate` for scores and a "
            "time-space diagram",
            file=sys.stderr,
        )
        sys.exit(2)
    name = cfg.policies[0]
    ckpt = trained_env = None
    if name in TRAINED_POLICIES:
        ckpt = checkpoint_path(cfg)
        trained_env = checkpoint_env(ckpt)
    with tempfile.TemporaryDirectory(prefix="merge_rl_replay_") as tmp:
        for demand in cfg.demand:
            for seed in cfg.seeds:
                env_cfg = policy_env(name, demand, cfg.env, trained_env)
                extra = gui_args(env_cfg, cfg.speed, Path(tmp) / "view.xml")
                env_cfg = dataclasses.replace(
                    env_cfg, backend=Backend.traci, sumo_extra_args=[*env_cfg.sumo_extra_args, *extra]
                )
                env = MergeEnv(env_cfg)
                env.gui = True  # read by MergeEnv when it starts SUMO
                policy = make_policy(name, seed, None if ckpt is None else str(ckpt), env_cfg, cfg.rules)
                try:
                    env.set_seed(seed)
                    for episode in range(cfg.episodes):
                        with torch.no_grad():
                            r = env.rollout(10**7, policy, break_when_any_done=True, callback=_GuiView(env_cfg))
                        summary = episode_summary(r["next", "metrics"], env_cfg.episode_s)
                        print(
                            json.dumps(
                                {
                                    "policy": name,
                                    "demand": demand,
                                    "seed": seed,
                                    "episode": episode,
                                    **{k: round(v, 3) for k, v in summary.items()},
                                }
                            )
                        )
                except SumoError:
                    print("sumo-gui closed: replay ended")
                    return
                finally:
                    env.close()


def write_gif(cfg: EvalConfig) -> Path:
    """One episode of each of ``cfg.policies`` on the first demand and seed, as ``cfg.gif``."""
    demand, seed = cfg.demand[0], cfg.seeds[0]
    ckpt = trained_env = None
    if set(TRAINED_POLICIES) & set(cfg.policies):
        ckpt = checkpoint_path(cfg)
        trained_env = checkpoint_env(ckpt)
    trajectories = {}
    for name in cfg.policies:
        env_cfg = dataclasses.replace(policy_env(name, demand, cfg.env, trained_env), backend=Backend.libsumo)
        rows, trajectory = run_job(
            Job(name, demand, seed, 1, env_cfg, None if ckpt is None else str(ckpt), record=True, rules=cfg.rules)
        )
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in rows[0].items()}))
        trajectories[name] = trajectory
    road = cfg.env.road_model
    lanes = [(lane.lateral, lane.s0, lane.s0 + lane.length) for lane in road.lanes.values() if lane.kind != "internal"]
    path = merge_animation(
        trajectories,
        cfg.gif,
        merge_x=road.merge_points[0],
        x_range=view_range(cfg.env),
        speed=cfg.speed,
        title=f"demand {demand}, seed {seed}",
        lanes=lanes,
    )
    print(f"wrote {path}")
    return path


main = app(replay, config_name="evaluate")

if __name__ == "__main__":
    main()
