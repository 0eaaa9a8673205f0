"""Replay: sumo-gui at a watchable pace on the merge zone that closes itself, and a headless GIF."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from merge_rl.composition import compose
from merge_rl.config import Backend, ConfigError, RoadConfig
from merge_rl.evaluation.animation import AV_COLOUR, HDV_COLOUR, _Tracks
from merge_rl.replay import AV_RGBA, HDV_RGBA, _GuiView, gui_args, view_range

REPLAY = [sys.executable, "-m", "merge_rl.replay"]


def _headless_env():
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


def test_speed_sets_sumo_gui_delay_per_step_and_the_gui_quits_at_the_end(tmp_path):
    env = compose(["env.step_length_s=0.25"], config_name="evaluate").env
    settings = tmp_path / "view.xml"
    args = gui_args(env, speed=2.0, settings=settings)
    assert args[args.index("--delay") + 1] == "125"  # 0.25 s of simulation every 125 ms: 2x real time
    assert "--quit-on-end" in args and "--start" in args  # no "close all open files?" dialog at the end
    assert args[args.index("--gui-settings-file") + 1] == str(settings)
    assert '<delay value="125"/>' in settings.read_text()
    assert compose([], config_name="evaluate").speed == 1.0  # real time by default


@pytest.mark.parametrize(
    "override,expected",
    [("speed=0", "speed must be > 0"), ("gif=out.png", "gif must be a path ending in .gif or null")],
)
def test_bad_replay_options_are_one_line_errors(override, expected):
    with pytest.raises(ConfigError, match=expected):
        compose([override], config_name="evaluate")


def test_the_view_is_the_merge_zone():
    env = compose([], config_name="evaluate").env
    assert view_range(env) == (100.0, 400.0)  # 200 m before the lane end at 300 m, 100 m after
    short = dataclasses.replace(env, road=RoadConfig(approach_length_m=150.0, downstream_length_m=50.0))
    assert view_range(short) == (0.0, 200.0)  # clipped to the road


def test_without_a_display_replay_says_so_in_one_line_and_points_to_the_gif():
    proc = subprocess.run(
        [*REPLAY, "policies=[keep_lane]"], capture_output=True, text=True, timeout=120, env=_headless_env()
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().count("\n") == 0 and "needs a display" in proc.stderr and "gif=" in proc.stderr


@pytest.fixture
def virtual_display():
    """An Xvfb server for sumo-gui (skipped where Xvfb is not installed)."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    display = f":{100 + os.getpid() % 400}"
    server = subprocess.Popen(
        [xvfb, display, "-screen", "0", "1920x1080x24"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 20
    while not Path(f"/tmp/.X11-unix/X{display[1:]}").exists() and time.time() < deadline:
        time.sleep(0.1)
    yield display
    server.terminate()
    server.wait(timeout=20)


def _sumo_gui_pids() -> set[int]:
    pids = set()
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().split(b"\0")[0].endswith(b"sumo-gui"):
                pids.add(int(proc.name))
        except OSError:
            pass
    return pids


def test_sumo_gui_shows_the_merge_zone_with_avs_and_hdvs_in_their_colours(virtual_display, monkeypatch, tmp_path):
    import torch

    from merge_rl.envs import MergeEnv
    from merge_rl.policies import make_rule_policy
    from merge_rl.scenario import is_av

    monkeypatch.setenv("DISPLAY", virtual_display)
    cfg = compose(["env.episode_s=30", "env.demand=high", "env.av_share=0.5"], config_name="evaluate").env
    cfg = dataclasses.replace(cfg, backend=Backend.traci, sumo_extra_args=gui_args(cfg, 100.0, tmp_path / "v.xml"))
    env = MergeEnv(cfg)
    env.gui = True
    view, seen = _GuiView(cfg), {}

    def check(e, td):
        view(e, td)
        api = e.session.api
        seen["boundary"] = api.gui.getBoundary("View #0")
        for vid in e.session.vehicles():
            seen.setdefault("av" if is_av(vid) else "hdv", tuple(api.vehicle.getColor(vid)))

    try:
        env.set_seed(1003)
        with torch.no_grad():
            env.rollout(10**7, make_rule_policy("always_merge"), break_when_any_done=True, callback=check)
    finally:
        env.close()
    (x0, _), (x1, _) = seen["boundary"]
    assert x0 <= 100.0 + 5 and x1 >= 400.0 - 5 and x1 - x0 < 450  # the merge zone, not the whole 800 m road
    assert seen["av"] == AV_RGBA and seen["hdv"] == HDV_RGBA and AV_RGBA != HDV_RGBA


def test_replay_in_sumo_gui_ends_by_itself_without_a_dialog(virtual_display):
    before = _sumo_gui_pids()
    env = {**_headless_env(), "DISPLAY": virtual_display}
    proc = subprocess.run(
        [
            *REPLAY,
            "policies=[gap_acceptance]",
            "demand=[high]",
            "seeds=[1003]",
            "episodes=2",
            "env.episode_s=15",
            "speed=30",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 2 and '"policy": "gap_acceptance"' in lines[0]
    assert "sumo-gui closed" not in proc.stdout
    assert _sumo_gui_pids() - before == set()  # sumo-gui quit on its own (--quit-on-end)


def test_tracks_interpolate_position_and_lane_between_decisions():
    tracks = _Tracks(
        {
            "time": [0.0, 2.0, 0.0],
            "vehicle": ["av.1", "av.1", "hdv.2"],
            "x": [200.0, 220.0, 50.0],
            "lane": [0, 1, 1],
            "av": [True, True, False],
        }
    )
    x, lane, av = tracks.at(1.0)  # hdv.2 was seen at t = 0 only: gone by t = 1
    np.testing.assert_allclose(x, [210.0])
    np.testing.assert_allclose(lane, [0.5])  # half-way through its lane change
    assert av.tolist() == [True]
    x, _, av = tracks.at(0.0)
    assert sorted(x.tolist()) == [50.0, 200.0] and sorted(av.tolist()) == [False, True]


def _pixels(gif: Path):
    from PIL import Image

    im = Image.open(gif)
    frames, duration_ms = [], 0
    for i in range(im.n_frames):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB")))
        duration_ms += im.info["duration"]
    return im.size, frames, duration_ms


def test_a_headless_gif_of_two_policies_on_the_same_traffic(tmp_path):
    gif = tmp_path / "merge.gif"
    proc = subprocess.run(
        [
            *REPLAY,
            f"gif={gif}",
            "policies=[always_merge,keep_lane]",
            "demand=[high]",
            "seeds=[1003]",
            "env.episode_s=15",
            "speed=3",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=_headless_env(),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(rows) == 2 and '"always_merge"' in rows[0] and '"keep_lane"' in rows[1]
    assert f"wrote {gif}" in proc.stdout
    size, frames, duration_ms = _pixels(gif)
    # from t = 0 to the last recorded decision (13.5 s: the rollout stops at the truncation at 15 s
    # before its callback), a frame every speed / fps = 0.3 s, each shown for 100 ms
    assert len(frames) == round(13.5 / 0.3) + 1 and duration_ms == len(frames) * 100 and size[0] == 800
    red = np.array([int(AV_COLOUR[i : i + 2], 16) for i in (1, 3, 5)])
    grey = np.array([int(HDV_COLOUR[i : i + 2], 16) for i in (1, 3, 5)])
    last = frames[-1].astype(int)
    assert (np.abs(last - red).sum(-1) < 30).sum() > 50  # AVs drawn (red boxes)
    assert (np.abs(last - grey).sum(-1) < 30).sum() > 50  # human-driven vehicles drawn (grey boxes)
    assert not np.array_equal(frames[0], frames[-1])  # the traffic moves
