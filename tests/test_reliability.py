"""Reliability: bad input refused in one line, simulator faults surface with seed and sim time,
interrupted training (kill -9, a killed worker) loses at most one checkpoint interval, numerical
faults are skipped and counted, and same seed + config give the same training.

Training runs go to subprocesses (libsumo: one simulation per process). The bad-input table here
adds to tests/test_config.py (11 range + 5 compose + 4 CLI cases), tests/test_evaluate.py and the
broken SUMO files of tests/scenario/test_custom_files.py (19 cases).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException
from torchrl.checkpoint import Checkpoint, GlobalRNGState
from torchrl.collectors import Collector

import merge_rl
from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.envs import MergeEnv
from merge_rl.envs.sumo_session import SumoError
from merge_rl.envs.synthetic import SyntheticMergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import resolve_checkpoint
from merge_rl.training.update import make_buffer, optimise

TRAIN = [sys.executable, "-m", "merge_rl.train", "experiment=smoke", "logger.eval_every=0"]
FPB = 240  # experiment=smoke frames per batch


def _train(run_dir, *overrides, timeout=300):
    return subprocess.run([*TRAIN, f"run_dir={run_dir}", *overrides], capture_output=True, text=True, timeout=timeout)


def _steps(run_dir, name="loss_objective"):
    text = (Path(run_dir) / "scalars" / f"{name}.csv").read_text()
    return [int(float(r.split(",")[0])) for r in text.splitlines() if r]


def _counters(path):
    return Checkpoint.manifest(path)["metadata"]["counters"]


def _config_yaml(run_dir):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(Path(run_dir) / "config.yaml"))


def _wait_rows(proc, run_dir, n, timeout=240):
    f = Path(run_dir) / "scalars" / "loss_objective.csv"
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        if f.is_file() and len(f.read_text().splitlines()) >= n:
            return
        time.sleep(0.2)
    proc.kill()
    pytest.fail(f"training logged fewer than {n} iterations in {timeout} s")


def _children(pid):
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


# --------------------------------------------------------------------------------------------
# 1. bad inputs
# --------------------------------------------------------------------------------------------
# (override, text the one-line ConfigError must contain: the field and the allowed range/values)
BAD_RANGE = [
    ("algo.lr=0", "algo.lr must be > 0"),
    ("algo.gamma=1.5", "algo.gamma must be in [0, 1]"),
    ("algo.epochs=0", "algo.epochs must be an integer > 0"),
    ("algo.clip_epsilon=-0.1", "algo.clip_epsilon must be > 0"),
    ("algo.minibatch_size=0", "algo.minibatch_size must be an integer > 0"),
    ("algo.name=sac", "algo.name must be 'poca', the algorithm of this config (choose an algorithm with algo=<name>"),
    ("collector.workers=0", "collector.workers must be an integer > 0"),
    ("collector.frames_per_batch=-1", "collector.frames_per_batch must be an integer > 0"),
    ("collector.total_frames=0", "collector.total_frames must be an integer > 0"),
    ("model.heads=3", "model.heads must be an integer > 0 dividing model.hidden=64"),
    ("model.hidden=0", "model.hidden must be an integer > 0"),
    ("model.neighbour_hidden=6", "model.neighbour_hidden must be null or an integer > 0 divisible by model.heads=4"),
    ("model.neighbour_hidden=0", "model.neighbour_hidden must be null or an integer > 0"),
    ("logger.checkpoint_every=0", "logger.checkpoint_every must be an integer > 0"),
    ("logger.eval_every=-1", "logger.eval_every must be an integer >= 0"),
    ("env.right_lane_share=-0.1", "env.right_lane_share must be in [0, 1]"),
    ("env.episode_s=0", "env.episode_s must be > 0"),
    ("env.reward.collision_penalty=-1", "env.reward.collision_penalty must be >= 0"),
]
# refused by Hydra while composing (type / enum / config group): field and allowed values named
BAD_COMPOSE = [
    ("algo=sac", ["algo/sac", "poca", "mappo", "ippo"]),
    ("env.control=human", ["env.control", "rl", "lc2013"]),
    ("env.collision_action=explode", ["env.collision_action", "remove", "warn"]),
    ("algo.group_reward=max", ["algo.group_reward", "mean", "own_plus_mean", "sum"]),
    ("algo.lr_schedule=cosine", ["algo.lr_schedule", "constant", "linear"]),
    ("logger.backend=mlflow", ["logger.backend", "csv", "tensorboard", "wandb"]),
    ("collector.backend=slurm", ["collector.backend", "local", "ray"]),
    ("collector.on_worker_failure=retry", ["collector.on_worker_failure", "stop", "restart"]),
    ("logger.best_by=loss", ["logger.best_by", "episode_reward", "validation"]),
]


# sizes and rates beyond what the road or any machine can hold: (overrides, start of the one-line message)
BAD_BOUNDS = [
    (
        ["env.max_agents=121"],
        "env.max_agents must be <= 120, the cars that fit bumper to bumper on the road's zone lanes",
    ),
    (["road.approach_length_m=100", "env.max_agents=41"], "env.max_agents must be <= 40,"),
    (
        ["env.max_neighbours=8"],
        "env.max_neighbours must be <= 7, the other cars that fit bumper to bumper within +-8 m on 2 lanes",
    ),
    (["env.neighbour_range_m=20", "env.max_neighbours=18"], "env.max_neighbours must be <= 17,"),
    (["env.demand_levels_vph.high=6000"], "env.demand_levels_vph.high must be <= 5538 veh/h, what the 2 entry lanes"),
    (
        ["env.speed_limit_mps=10", "env.demand=low", "env.demand_levels_vph.low=4200"],
        "env.demand_levels_vph.low must be <= 4114 veh/h, what the 2 entry lanes take at 10 m/s",
    ),
    (["env.step_length_s=0.0005", "env.action_interval_s=0.002"], "env.step_length_s must be >= 0.001 s"),
    (["env.step_length_s=2", "env.action_interval_s=4"], "env.step_length_s must be <= the drivers' reaction time tau"),
    (
        ["env.action_interval_s=15"],
        "env.action_interval_s must be <= 12 s, the time to cross the 300 m along which lane 'approach_0' can merge",
    ),
    (["env.episode_s=1"], "env.episode_s must be >= env.action_interval_s=1.5"),
    (["env.episode_s=1e12"], "env.episode_s must be shorter: one episode of 666666666667 decisions is"),
    (["env.flow_segment_s=1e-9"], "env.flow_segment_s must be >= env.step_length_s=0.25"),
    (["env.neighbour_range_m=1000"], "env.neighbour_range_m must be <= 800 m, the length of the road"),
    (["env.reward.merge_threshold_m=301"], "env.reward.merge_threshold_m must be <= 300 m, the road's approach"),
    (["env.stuck_distance_m=400"], "env.stuck_distance_m must be <= 300 m, the road's approach"),
    (["road=on_ramp", "env.max_agents=300"], "env.max_agents must be <= 253, the cars that fit"),
    (
        ["road=lane_drop_3", "env.max_neighbours=12"],
        "env.max_neighbours must be <= 11, the other cars that fit bumper to bumper within +-8 m on 3 lanes",
    ),
    (["learner_threads=0"], "learner_threads must be null or an integer > 0"),
    (["logger.best_by=validation", "logger.eval_seeds=[]"], "logger.eval_seeds must name at least one seed"),
    (["collector.workers=1000000"], "collector.workers must be <= "),
    (
        ["collector.frames_per_batch=1000000000", "collector.total_frames=1000000000"],
        "collector.frames_per_batch is too large for this machine's ",
    ),
    (["model.hidden=1000000", "model.heads=1"], "model.hidden is too large for this machine's "),
    (
        [
            "collector.frames_per_batch=10000000",
            "collector.total_frames=10000000",
            "algo.minibatch_size=10000000",
            "model.hidden=256",
        ],
        "algo.minibatch_size is too large for this machine's ",
    ),
    (["algo.minibatch_size=4096"], "algo.minibatch_size must be <= collector.frames_per_batch=2048"),
    (["collector.total_frames=1000"], "collector.total_frames must be >= collector.frames_per_batch=2048"),
]


@pytest.mark.parametrize("overrides,expected", BAD_BOUNDS, ids=[" ".join(o) for o, _ in BAD_BOUNDS])
def test_sizes_beyond_the_road_or_the_machine_are_one_line_errors_naming_the_field(overrides, expected):
    with pytest.raises(ConfigError) as info:
        compose(overrides)
    msg = str(info.value)
    assert msg.startswith(expected) and "\n" not in msg and ", got " in msg, msg


def test_evaluation_workers_beyond_the_machines_memory_are_refused():
    with pytest.raises(ConfigError, match=r"^workers must be <= \d+: each SUMO worker process holds 0.5 GiB"):
        compose(["workers=1000000"], config_name="evaluate")


def test_the_largest_accepted_sizes_compose():
    """The bounds sit exactly at the road's capacity: its edge is accepted."""
    cfg = compose(
        [
            "env.max_agents=120",
            "env.max_neighbours=7",
            "env.demand_levels_vph.high=5538",
            "env.action_interval_s=12",
            "env.step_length_s=1",
            "env.reward.merge_threshold_m=300",
        ]
    )
    assert cfg.env.max_agents == 120 and cfg.env.steps_per_action == 12


def test_a_batch_beyond_memory_stops_the_cli_in_one_line_before_any_process_starts():
    start = time.time()
    proc = _cli("collector.frames_per_batch=1000000000", "collector.total_frames=1000000000")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.startswith("merge_rl: error: collector.frames_per_batch is too large for this machine's ")
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert time.time() - start < 120


@pytest.mark.parametrize("override,expected", BAD_RANGE)
def test_out_of_range_values_are_one_line_errors_naming_the_field(override, expected):
    with pytest.raises(ConfigError) as info:
        compose([override])
    msg = str(info.value)
    assert expected in msg and "\n" not in msg and ", got " in msg, msg


@pytest.mark.parametrize("override,expected", BAD_COMPOSE)
def test_unknown_names_fail_while_composing_with_the_allowed_values(override, expected):
    with pytest.raises((HydraException, OmegaConfBaseException)) as info:
        compose([override])
    chain, exc = [], info.value
    while exc is not None:
        chain.append(str(exc))
        exc = exc.__cause__
    text = "\n".join(chain)
    for word in expected:
        assert word in text, text


def test_a_file_or_folder_that_is_not_a_checkpoint_is_refused(tmp_path):
    junk = tmp_path / "notes.txt"
    junk.write_text("not a checkpoint")
    with pytest.raises(ConfigError, match="neither a checkpoint nor a folder") as info:
        merge_rl.load_policy(junk)
    assert "\n" not in str(info.value)
    (tmp_path / "checkpoints" / "checkpoint-000000000240").mkdir(parents=True)  # no manifest
    with pytest.raises(ConfigError, match="^checkpoint: no checkpoint found"):
        merge_rl.load_policy(tmp_path)


# --------------------------------------------------------------------------------------------
# a small single-worker run: the checkpoint for the config-mismatch cases and determinism run A
# --------------------------------------------------------------------------------------------
# one learner thread: the update's float rounding depends on the thread count, which by default follows the load
DETERMINISM = ["collector.workers=1", "collector.total_frames=480", "learner_threads=1"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("small") / "a"
    proc = _train(run_dir, *DETERMINISM)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def test_checkpoint_of_another_config_loads_by_its_own_config(small_run, make_env):
    # trained with experiment=smoke's model.hidden=32; load_policy rebuilds from the stored config
    policy = merge_rl.load_policy(small_run, which="latest")
    shapes = {tuple(p.shape) for p in policy.parameters()}
    assert (32, 32) in shapes and (64, 64) not in shapes  # the checkpoint's width, not the default 64
    env = make_env(["env.episode_s=15"])  # another scenario config: same observation contract
    env.set_seed(0)
    r = env.rollout(5, policy)
    assert r["agents", "action"].shape == (5, env.n_slots)


@pytest.mark.parametrize("group,lenient", [("collector", True), ("logger", True), ("env", False), ("model", False)])
def test_a_stored_field_this_code_lacks_is_dropped_where_it_cannot_matter(small_run, monkeypatch, group, lenient):
    """A collector or logger option removed since the checkpoint was written is dropped; an env or
    model field is refused (the policy may depend on it)."""
    from merge_rl.training import checkpoints

    path = resolve_checkpoint(small_run, "latest")
    as_written = checkpoints.checkpoint_config(path)
    stored = checkpoints.stored_config(path)
    stored[group] = {**stored[group], "option_since_removed": True}
    monkeypatch.setattr(checkpoints, "stored_config", lambda _: stored)
    if lenient:
        assert checkpoints.checkpoint_config(path) == as_written  # the extra field dropped, the rest as stored
    else:
        with pytest.raises(ConfigError, match="incompatible config: .*option_since_removed"):
            checkpoints.checkpoint_config(path)


def _cli(*overrides):
    return subprocess.run(
        [sys.executable, "-m", "merge_rl.train", *overrides], capture_output=True, text=True, timeout=180
    )


@pytest.fixture
def cli_cases(small_run, tmp_path):
    junk = tmp_path / "notes.txt"
    junk.write_text("x")
    (tmp_path / "empty").mkdir()
    return {
        "nonexistent": (["resume=/nonexistent/run"], ["resume", "not found"], 2),
        "file": ([f"resume={junk}"], ["resume:", "neither a checkpoint nor a folder"], 2),
        "empty_dir": ([f"resume={tmp_path / 'empty'}"], ["resume: no checkpoint found"], 2),
        "other_model": (
            ["experiment=smoke", "model.hidden=16", f"resume={small_run}"],
            ["resume:", "model.hidden=32 (this run: 16)"],
            2,
        ),
        "other_algo": (
            ["experiment=smoke", "algo=mappo", f"resume={small_run}"],
            ["resume:", "algo.name='poca' (this run: 'mappo')"],
            2,
        ),
        "other_max_agents": (
            [f"resume={small_run}", "env.max_agents=8"],
            ["resume:", "env.max_agents=16 (this run: 8)"],
            2,
        ),
        "other_actions": (
            [f"resume={small_run}", "scenario=cooperative"],
            ["resume:", "env.actions='merge' (this run: 'cooperative')"],
            2,
        ),
        "sumo_refuses_extra_args": (
            ["experiment=smoke", "env.sumo_extra_args=[--bogus-option]"],
            [
                "env.sumo_extra_args=[--bogus-option]: SUMO refused them: ",
                "No option with the name 'bogus-option' exists.",
            ],
            2,
        ),
        "unknown_group_option": (["algo=sac"], ["algo/sac", "poca"], 1),
        "bad_enum": (["env.control=human"], ["env.control", "lc2013"], 1),
        "bad_range": (["model.heads=3"], ["model.heads must be an integer > 0 dividing model.hidden=64"], 2),
        "missing_net_file": (
            ["road.net_file=/nonexistent/road.net.xml"],
            ["road.net_file='/nonexistent/road.net.xml' does not exist"],
            2,
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "nonexistent",
        "file",
        "empty_dir",
        "other_model",
        "other_algo",
        "other_max_agents",
        "other_actions",
        "sumo_refuses_extra_args",
        "unknown_group_option",
        "bad_enum",
        "bad_range",
        "missing_net_file",
    ],
)
def test_cli_refuses_bad_input_in_a_line_without_traceback(cli_cases, small_run, case):
    overrides, expected, code = cli_cases[case]
    config_before = (small_run / "config.yaml").read_text()
    proc = _cli(*overrides)
    assert proc.returncode == code, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "size mismatch" not in proc.stderr, proc.stderr[-2000:]
    for word in expected:
        assert word in proc.stderr, proc.stderr[-2000:]
    if code == 2:  # our own errors: exactly one line
        assert proc.stderr.strip().count("\n") == 0 and proc.stderr.startswith("merge_rl: error: ")
    # a refused resume writes nothing into the run folder
    assert (small_run / "config.yaml").read_text() == config_before


def test_resume_takes_the_runs_stored_config_with_the_overrides_on_top(small_run):
    """Not the defaults: the run's own budget, batch, workers and model; an override on top, checked
    against the run's batch size (960 frames would be refused against the default batch of 2048)."""
    from merge_rl.training.resume import resumed_config

    plain = [f"resume={small_run}"]
    cfg, changed = resumed_config(compose(plain, validate=False), plain)
    assert changed == [] and cfg.resume == str(small_run)
    assert (cfg.collector.total_frames, cfg.collector.frames_per_batch, cfg.collector.workers) == (480, FPB, 1)
    assert (cfg.model.hidden, cfg.logger.eval_every, cfg.env.episode_s) == (32, 0, 90.0)
    extended = [*plain, "collector.total_frames=960"]
    cfg, changed = resumed_config(compose(extended, validate=False), extended)
    assert changed == ["collector.total_frames=960"] and cfg.collector.total_frames == 960
    assert cfg.collector.frames_per_batch == FPB and cfg.model.hidden == 32
    # a Config without its override list (the Python API): the fields that differ from the defaults
    cfg, changed = resumed_config(compose([*extended, "experiment=smoke", "collector.workers=1"]), None)
    assert cfg.collector.total_frames == 960 and "collector.total_frames=960" in changed


def test_a_resume_override_extends_the_run(small_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(small_run, run_dir)  # the shared run stays as it is
    proc = subprocess.run(
        [sys.executable, "-m", "merge_rl.train", f"resume={run_dir}", f"collector.total_frames={3 * FPB}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (
        f"resume: continuing {run_dir} with its stored config (overrides: collector.total_frames={3 * FPB})"
        in proc.stdout
    ), proc.stdout[-2000:]
    assert _steps(run_dir) == [FPB, 2 * FPB, 3 * FPB]
    assert _counters(resolve_checkpoint(run_dir, "latest")) == {"iteration": 3, "frames": 3 * FPB}
    saved = _config_yaml(run_dir)
    assert saved["collector"]["total_frames"] == 3 * FPB and saved["collector"]["workers"] == 1
    assert saved["model"]["hidden"] == 32


# --------------------------------------------------------------------------------------------
# 6. determinism
# --------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_same_seed_and_config_give_identical_single_worker_training(small_run, tmp_path):
    other = tmp_path / "b"
    proc = _train(other, *DETERMINISM)
    assert proc.returncode == 0, proc.stderr[-3000:]
    names = sorted(p.stem for p in (small_run / "scalars").glob("*.csv") if not p.stem.endswith("_s"))
    assert {
        "loss_objective",
        "loss_critic",
        "loss_entropy",
        "loss",
        "grad_norm_actor",
        "grad_norm_critic",
        "team_reward",
        "decision_share",
        "policy_kl",
    } <= set(names)
    for name in names:  # every logged number except wall-clock timings (collect_s, optimise_s)
        a = (small_run / "scalars" / f"{name}.csv").read_text()
        assert a == (other / "scalars" / f"{name}.csv").read_text(), name
    assert _steps(small_run) == [240, 480]
    sa = Checkpoint.manifest(resolve_checkpoint(small_run, "latest"))
    cfg = compose(["experiment=smoke"])
    losses = []
    for run in (small_run, other):
        _, loss = build_learner(cfg, MergeEnv(cfg.env))
        Checkpoint(loss=loss).load(resolve_checkpoint(run, "latest"), components=["loss"])
        losses.append(loss.state_dict())
    assert losses[0].keys() == losses[1].keys()
    for key in losses[0]:
        assert torch.equal(losses[0][key], losses[1][key]), key
    assert sa["metadata"]["counters"] == {"iteration": 2, "frames": 480}


# --------------------------------------------------------------------------------------------
# 3. kill -9 between checkpoint writes, half-written checkpoints, resume
# --------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_kill9_loses_at_most_one_interval_and_resume_restores_the_last_checkpoint(tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    total = 5 * FPB
    proc = subprocess.Popen(
        [*TRAIN, f"run_dir={run_dir}", f"collector.total_frames={total}", "logger.checkpoint_every=2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_rows(proc, run_dir, 3)  # iterations 1-3 logged; checkpoint at iteration 2 only
    finally:
        children = _children(proc.pid)
        proc.kill()  # SIGKILL: no handler runs
        proc.communicate(timeout=60)
        for pid in children:  # its collector workers, orphaned by the kill
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert proc.returncode == -signal.SIGKILL
    logged = _steps(run_dir)
    latest = resolve_checkpoint(run_dir, "latest")
    frames = _counters(latest)["frames"]
    assert frames % (2 * FPB) == 0 and frames >= 2 * FPB
    assert max(logged) - frames <= 2 * FPB  # at most one checkpoint interval of iterations lost
    assert Checkpoint.is_checkpoint(latest)

    # what a kill -9 during a write leaves behind (torchrl stages under a hidden name, then renames),
    # plus a truncated and an empty checkpoint folder: none of them is ever picked
    ckpts = run_dir / "checkpoints"
    stage = ckpts / f".checkpoint-{999999:012d}.stage-0123456789abcdef"
    (stage / "components" / "000_loss").mkdir(parents=True)
    (stage / "components" / "000_loss" / "state.json").write_text('{"kind": "dic')
    truncated = ckpts / f"checkpoint-{999999:012d}"
    truncated.mkdir()
    (truncated / "manifest.json").write_text((latest / "manifest.json").read_text()[:100])
    (ckpts / f"checkpoint-{999998:012d}").mkdir()
    (ckpts / f"checkpoint-{999997:012d}.torchrl").write_bytes(b"PK\x03\x04 truncated zip")
    assert resolve_checkpoint(run_dir, "latest") == latest
    assert resolve_checkpoint(run_dir, "best") in set(ckpts.iterdir()) - {truncated}
    assert not Checkpoint.is_checkpoint(truncated)

    # resume with no override: the run's own config, to its own total_frames; logs continue without
    # gap or duplicate
    proc = subprocess.run(
        [sys.executable, "-m", "merge_rl.train", f"resume={run_dir}"], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resume: continuing {run_dir} with its stored config (overrides: none)" in proc.stdout
    for name in ("loss_objective", "team_reward", "merge_rate", "lr"):
        assert _steps(run_dir, name) == list(range(FPB, total + 1, FPB)), name
    resumed = resolve_checkpoint(run_dir, "latest")
    assert _counters(resumed) == {"iteration": total // FPB, "frames": total}
    saved = _config_yaml(run_dir)
    assert saved["collector"]["total_frames"] == total and saved["logger"]["checkpoint_every"] == 2

    # the resumed learner state is the checkpoint's: parameters, optimiser, scheduler, counters, RNG
    created = []

    class RecordingAdam(torch.optim.Adam):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            created.append(self)

    monkeypatch.setattr(torch.optim, "Adam", RecordingAdam)
    cfg = compose(["experiment=smoke", "logger.eval_every=0", f"resume={run_dir}", f"collector.total_frames={total}"])
    from merge_rl.training.loop import train

    out = train(cfg)  # nothing left to train: returns right after loading
    assert out["final"] == {}
    assert f"{total} of {total} frames already trained" in capsys.readouterr().out
    rng_after_resume = torch.get_rng_state()
    opt = created[0]
    _, ref_loss = build_learner(cfg, MergeEnv(cfg.env))
    ref_opt = torch.optim.Adam(ref_loss.parameters())
    Checkpoint(loss=ref_loss, optimiser=ref_opt, rng=GlobalRNGState()).load(
        resumed, components=["loss", "optimiser", "rng"]
    )
    assert torch.equal(rng_after_resume, torch.get_rng_state())
    params = opt.param_groups[0]["params"]
    ref_params = list(ref_loss.parameters())
    assert len(params) == len(ref_params)
    for p, q in zip(params, ref_params):
        assert torch.equal(p, q)
    s, r = opt.state_dict(), ref_opt.state_dict()
    assert s["param_groups"][0]["lr"] == r["param_groups"][0]["lr"]
    assert s["state"].keys() == r["state"].keys() and len(s["state"]) == len(params)
    for k in s["state"]:
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(s["state"][k][name], r["state"][k][name])


# --------------------------------------------------------------------------------------------
# 2. simulator faults
# --------------------------------------------------------------------------------------------
def _step(env, td, action=0):
    td = td.set(("agents", "action"), torch.full((env.n_slots,), action, dtype=torch.long))
    return env.step(td)["next"].exclude("metrics")


def _run_until_agents(env, td, steps=60):
    for _ in range(steps):
        td = _step(env, td)
        if td["agents", "mask"].any():
            return td
    pytest.fail("no AV entered the zone")


def test_sumo_dying_mid_episode_is_a_sumo_error_naming_seed_and_time(make_env):
    env = make_env(["env.episode_s=60"])
    env.set_seed(5)
    td = env.reset()
    for _ in range(3):
        td = _step(env, td)
    now = env.session.time
    assert now == pytest.approx(3 * env.config.action_interval_s)
    env.session.api.close()  # the simulation goes away behind the env's back
    with pytest.raises(SumoError) as info:
        _step(env, td)
    msg = str(info.value)
    assert f"seed {env.episode_seed}" in msg and f"sim time {now:.1f} s" in msg, msg


def test_traci_sumo_process_killed_is_a_sumo_error_naming_seed_and_time(make_env):
    env = make_env(["env.episode_s=60", "env.backend=traci"])
    env.set_seed(6)
    td = env.reset()
    for _ in range(2):
        td = _step(env, td)
    now = env.session.time
    process = env.session.api._process  # the sumo binary behind the socket
    process.kill()
    process.wait(timeout=30)
    with pytest.raises(SumoError) as info:
        _step(env, td)
    msg = str(info.value)
    assert f"seed {env.episode_seed}" in msg and f"sim time {now:.1f} s" in msg, msg


def test_a_failing_lane_change_request_is_a_sumo_error(make_env):
    env = make_env(["env.episode_s=60"])
    env.set_seed(7)
    env.reset()
    with pytest.raises(SumoError, match=rf"sim time 0.0 s \(seed {env.episode_seed}\).*no-such-vehicle"):
        env.session.request_lane_change("no-such-vehicle", 1, 1.5)


def test_vehicles_teleported_by_sumo_free_their_slots(make_env):
    """AVs that keep to the ending lane jam at its end and SUMO teleports them (time_to_teleport 5 s):
    their slots are released (agent done) and the masks keep matching SUMO's own vehicle list."""
    from merge_rl.envs import metrics_dict
    from merge_rl.policies import make_rule_policy
    from merge_rl.scenario import is_av

    APPROACH_EDGE = "approach"  # the lane-drop road's controlled edge

    env = make_env(
        [
            "env.episode_s=120",
            "env.av_share=1.0",
            "env.right_lane_share=0.8",
            "env.time_to_teleport_s=5",
            "env.demand=high",
        ]
    )
    env.set_seed(8)
    td, policy, api = env.reset(), make_rule_policy("keep_lane"), None
    teleported_in_slot = 0
    for _ in range(80):
        held = dict(env.slots.occupied())
        lanes = env.session.api.vehicle
        on_ending_lane = {slot for slot, vid in held.items() if lanes.getLaneID(vid) == "approach_0"}
        td = env.step(policy(td))
        nxt, api = td["next"], env.session.api
        events = metrics_dict(nxt["metrics"])
        road = {v: api.vehicle.getRoadID(v) for v in api.vehicle.getIDList()}
        for slot, vid in held.items():
            if road.get(vid, "") != APPROACH_EDGE:  # left the zone, arrived or is being teleported
                assert nxt["agents", "done"][slot].item() and vid not in env.slots.slot_of
                # keep_lane never merges: an AV leaving the ending lane was teleported by SUMO
                teleported_in_slot += int(slot in on_ending_lane)
                assert slot not in on_ending_lane or events["teleports"] > 0
        mask = nxt["agents", "mask"]
        in_zone = {v for v, r in road.items() if is_av(v) and r == APPROACH_EDGE}
        assert {
            env.slots.vehicle_of[i] for i in torch.nonzero(mask).flatten().tolist()
        } == in_zone - env.episode.overflow
        td = nxt.exclude("metrics")
    assert teleported_in_slot > 0


@pytest.mark.slow
def test_a_killed_collector_worker_stops_training_cleanly_with_the_last_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [*TRAIN, f"run_dir={run_dir}", "collector.total_frames=24000"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_rows(proc, run_dir, 1)
        workers = [k for k in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(workers) == 2, workers  # collector.workers=2 (the other child: the resource tracker)
        os.kill(workers[-1], signal.SIGKILL)
        killed = time.time()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert time.time() - killed < 60
    assert proc.returncode == 2, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    assert "a collector worker died" in err and "exit code -9" in err and f"resume={run_dir}" in err
    latest = resolve_checkpoint(run_dir, "latest")
    assert _counters(latest)["frames"] >= FPB
    policy = merge_rl.load_policy(run_dir, which="latest")
    assert policy is not None


def test_checkpoint_files_are_fsynced_before_the_rename_and_the_rename_after(tmp_path, monkeypatch):
    from torchrl.checkpoint import CheckpointRotation

    from merge_rl.training.checkpoints import DurableCheckpoint

    events, real_fsync, real_replace = [], os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", str(src), str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    model = torch.nn.Linear(3, 2)
    optimiser = torch.optim.Adam(model.parameters())
    rotation = CheckpointRotation(tmp_path / "checkpoints", keep_last=2)
    saved = rotation.save(DurableCheckpoint(model=model, optimiser=optimiser), step=7)
    ((i, (_, stage, dst)),) = [(i, e) for i, e in enumerate(events) if e[0] == "replace" and e[2] == str(saved)]
    synced_before = {e[1] for e in events[:i] if e[0] == "fsync"}
    files = [f for f in saved.rglob("*")]
    assert any(f.is_file() for f in files)
    for f in files:  # every file and folder of the checkpoint, under its staging name
        assert str(Path(stage) / f.relative_to(saved)) in synced_before, f
    assert stage in synced_before
    assert ("fsync", str(saved.parent)) in events[i + 1 :]  # the rename itself
    fresh = torch.nn.Linear(3, 2)
    DurableCheckpoint(model=fresh).load(saved, components=["model"])
    assert torch.equal(fresh.weight, model.weight) and torch.equal(fresh.bias, model.bias)


def test_pushing_weights_to_a_dead_worker_raises_instead_of_hanging():
    from merge_rl.training.collection import make_collector as make_training_collector

    cfg = compose(["experiment=smoke"])
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    collector = make_training_collector(cfg, actor, 10 * FPB)
    try:
        next(iter(collector))
        os.kill(collector.procs[1].pid, signal.SIGKILL)  # may still look alive: the ack wait must notice
        start = time.time()
        with pytest.raises(RuntimeError, match=r"process failed: worker 1 \(exit code -9\)"):
            collector.update_policy_weights_()  # torchrl 0.14 alone would wait forever for worker 1's ack
        assert time.time() - start < 10
    finally:
        collector.shutdown()


@pytest.mark.slow
def test_a_killed_collector_worker_is_replaced_with_on_worker_failure_restart(tmp_path):
    run_dir = tmp_path / "run"
    total = 8 * FPB
    proc = subprocess.Popen(
        [
            *TRAIN,
            f"run_dir={run_dir}",
            f"collector.total_frames={total}",
            "collector.on_worker_failure=restart",
            "collector.max_restarts=1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_rows(proc, run_dir, 1)
        workers = [k for k in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(workers) == 2, workers
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-3000:]
    assert "a collector worker died" in err and "restart 1 of 1" in err, err[-3000:]
    steps = _steps(run_dir)
    assert steps == sorted(set(steps)) and steps[-1] == total  # every frame trained, no step logged twice
    assert steps == [FPB * (i + 1) for i in range(len(steps))]  # no gap: the lost batch is simply re-collected
    assert _counters(resolve_checkpoint(run_dir, "latest"))["frames"] == total


# --------------------------------------------------------------------------------------------
# 4. numerical faults
# --------------------------------------------------------------------------------------------
@pytest.fixture
def synthetic_batch():
    torch.manual_seed(0)
    env = SyntheticMergeEnv(8, 4, seed=0)
    actor, loss = build_learner(compose(["model.hidden=16", "model.heads=2", "algo.reward_scale=1.0"]), env)
    collector = Collector(env, actor, frames_per_batch=64, total_frames=64, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    loss.compute_targets(batch)
    buffer = make_buffer(64, 32)
    buffer.extend(batch.reshape(-1))
    return loss, buffer


def _nan_on_calls(loss, calls):
    forward, count = loss.forward, [0]

    def patched(td):
        out = forward(td)
        if count[0] in calls:
            out.set("loss_objective", out.get("loss_objective") * float("nan"))
        count[0] += 1
        return out

    loss.forward = patched
    return count


def _snapshot(loss):
    return [p.detach().clone() for p in loss.parameters()]


def test_a_nan_loss_step_is_skipped_without_touching_parameters(synthetic_batch):
    loss, buffer = synthetic_batch
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = _snapshot(loss)
    count = _nan_on_calls(loss, {0})
    out = optimise(loss, opt, buffer, epochs=1, minibatch_size=64, max_grad_norm=0.5)  # one minibatch
    assert count[0] == 1 and out["skipped_steps"] == 1
    assert all(torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    assert opt.state_dict()["state"] == {}  # Adam never stepped
    assert all(p.grad is None for p in loss.parameters())


def test_only_the_faulty_minibatch_is_skipped(synthetic_batch):
    loss, buffer = synthetic_batch
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = _snapshot(loss)
    count = _nan_on_calls(loss, {1})
    out = optimise(loss, opt, buffer, epochs=2, minibatch_size=32, max_grad_norm=0.5)  # 4 minibatches
    assert count[0] == 4 and out["skipped_steps"] == 1
    assert all(int(s["step"]) == 3 for s in opt.state_dict()["state"].values())
    assert any(not torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    assert all(torch.isfinite(torch.as_tensor(v)) for k, v in out.items())  # means over the good steps


def test_a_non_finite_gradient_step_is_skipped(synthetic_batch):
    loss, buffer = synthetic_batch
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = _snapshot(loss)
    first = next(loss.parameters())
    first.register_hook(lambda grad: grad * float("inf"))
    out = optimise(loss, opt, buffer, epochs=1, minibatch_size=64, max_grad_norm=0.5)
    assert out["skipped_steps"] == 1
    assert all(torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    assert opt.state_dict()["state"] == {}


def test_repeated_numerical_faults_stop_training_with_a_message(tmp_path):
    """entropy_coeff=1e39 passes validation (finite as a Python float) but overflows to inf in
    the loss's float32 buffer, so every minibatch's loss is non-finite and is skipped."""
    import subprocess
    import sys

    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            f"run_dir={run_dir}",
            "algo.entropy_coeff=1e39",
            "algo.max_faulty_iterations=2",
            "logger.eval_every=0",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "non-finite loss or gradient in 2 consecutive iterations" in proc.stderr
    assert "Traceback" not in proc.stderr
    # the first iteration's checkpoint (checkpoint_every=1 in the smoke preset) was written before
    assert (run_dir / "checkpoints").is_dir()
