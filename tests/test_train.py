"""The smoke preset trains end to end on SUMO; checkpoints round-trip; resume continues."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from torchrl.checkpoint import Checkpoint

import merge_rl
from merge_rl.composition import compose
from merge_rl.envs import MergeEnv
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import resolve_checkpoint


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("smoke")
    proc = subprocess.run(
        # one learner thread: the update's rounding depends on the thread count, which by default follows the load
        [sys.executable, "-m", "merge_rl.train", "experiment=smoke", f"run_dir={run_dir}", "learner_threads=1"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def test_smoke_training_writes_config_metrics_checkpoints_and_curve(smoke_run):
    assert (smoke_run / "config.yaml").is_file()
    rows = (smoke_run / "scalars" / "loss_objective.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [240, 480, 720]  # one row per iteration, x = env steps
    for name in ("episode_reward", "merge_rate", "collect_s", "optimise_s", "explained_variance"):
        assert (smoke_run / "scalars" / f"{name}.csv").is_file(), name
    assert (smoke_run / "learning_curve.png").stat().st_size > 1000
    # the keep-lane probe's P(merge) after every update: near the uniform policy's 0.5 this early
    probe = [r.split(",") for r in (smoke_run / "scalars" / "probe_p_merge.csv").read_text().splitlines()]
    assert [int(f) for f, _ in probe] == [240, 480, 720] and all(0.3 < float(v) < 0.7 for _, v in probe)
    # greedy evaluation on the held-out seed every 3 iterations (experiment=smoke)
    evals = (smoke_run / "scalars" / "eval_mean_travel_time_s.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in evals] == [720] and float(evals[0].split(",")[1]) > 0
    ckpts = sorted((smoke_run / "checkpoints").iterdir())
    assert len(ckpts) == 3 and all(Checkpoint.is_checkpoint(c) for c in ckpts)


def test_training_changed_the_policy(smoke_run):
    cfg = compose(["experiment=smoke"])
    _, trained = build_learner(cfg, MergeEnv(cfg.env))
    Checkpoint(loss=trained).load(resolve_checkpoint(smoke_run, "latest"), components=["loss"])
    torch.manual_seed(cfg.seed)  # the run's initial weights: same seed, same construction order
    _, initial = build_learner(cfg, MergeEnv(cfg.env))
    changed = [not torch.equal(a, b) for a, b in zip(initial.parameters(), trained.parameters())]
    assert any(changed)


def test_checkpoint_round_trip_restores_parameters_optimiser_and_counters(smoke_run, tmp_path):
    cfg = compose(["experiment=smoke"])
    path = resolve_checkpoint(smoke_run, "latest")
    _, loss = build_learner(cfg, MergeEnv(cfg.env))
    opt = torch.optim.Adam(loss.parameters())
    Checkpoint(loss=loss, optimiser=opt).load(path, components=["loss", "optimiser"])
    # save again and reload into fresh objects: everything equal
    Checkpoint(loss=loss, optimiser=opt).save(tmp_path / "again", metadata={"counters": {"frames": 720}})
    _, loss2 = build_learner(cfg, MergeEnv(cfg.env))
    opt2 = torch.optim.Adam(loss2.parameters())
    Checkpoint(loss=loss2, optimiser=opt2).load(tmp_path / "again")
    for a, b in zip(loss.state_dict().values(), loss2.state_dict().values()):
        assert torch.equal(a, b)
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    for k in s1["state"]:
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(s1["state"][k][name], s2["state"][k][name])
    assert Checkpoint.manifest(path)["metadata"]["counters"] == {"iteration": 3, "frames": 720}


def test_resume_continues_counters_and_logs_without_duplicates(smoke_run):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            f"resume={smoke_run}",
            "collector.total_frames=960",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    steps = [int(r.split(",")[0]) for r in (smoke_run / "scalars" / "loss_objective.csv").read_text().splitlines()]
    assert steps == [240, 480, 720, 960]
    latest = resolve_checkpoint(smoke_run, "latest")
    assert Checkpoint.manifest(latest)["metadata"]["counters"] == {"iteration": 4, "frames": 960}
    # the wall-clock goes on from the checkpoint's: a resumed run's training time is its whole time
    wall = [float(r.split(",")[1]) for r in (smoke_run / "scalars" / "wall_s.csv").read_text().splitlines()]
    assert len(wall) == 4 and wall == sorted(wall)
    assert Checkpoint.manifest(latest)["metadata"]["wall_s"] == pytest.approx(wall[-1], rel=1e-4)


def test_load_policy_is_greedy_and_acts_on_env_tensordicts(smoke_run, make_env):
    policy = merge_rl.load_policy(smoke_run)
    env = make_env(["experiment=smoke"])
    env.set_seed(0)
    r = env.rollout(40, policy)
    assert r.get(("agents", "action")).shape == (40, env.n_slots)
    legal = r["agents", "logits"].masked_fill(~r["agents", "action_mask"], float("-inf"))
    assert torch.equal(r["agents", "action"], legal.argmax(-1))  # argmax over the legal actions


def test_load_policy_refuses_a_folder_without_checkpoints(tmp_path):
    with pytest.raises(merge_rl.ConfigError, match="no checkpoint"):
        merge_rl.load_policy(tmp_path)


def test_sigterm_writes_a_final_checkpoint_and_resume_continues(tmp_path):
    import signal
    import time

    run_dir = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "merge_rl.train",
        "experiment=smoke",
        f"run_dir={run_dir}",
        "collector.total_frames=24000",
        "logger.checkpoint_every=1000",
        "logger.eval_every=0",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    scalars = run_dir / "scalars" / "loss_objective.csv"
    deadline = time.time() + 300
    while time.time() < deadline and not (scalars.is_file() and len(scalars.read_text().splitlines()) >= 2):
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    latest = resolve_checkpoint(run_dir, "latest")  # written on SIGTERM (checkpoint_every is 1000)
    frames = Checkpoint.manifest(latest)["metadata"]["counters"]["frames"]
    assert frames >= 480 and frames % 240 == 0
    proc = subprocess.run(
        [*args[:-3], f"resume={run_dir}", f"collector.total_frames={frames + 240}", "logger.eval_every=0"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    steps = [int(r.split(",")[0]) for r in scalars.read_text().splitlines()]
    assert steps == list(range(240, frames + 241, 240))


def test_the_api_functions_stay_functions_because_no_module_imports_the_entry_points():
    """``merge_rl.train`` / ``merge_rl.evaluate`` are functions; importing the ``python -m`` entry
    modules of the same names would rebind them, so no module of the project may import those."""
    import importlib
    import pkgutil

    for info in pkgutil.walk_packages(merge_rl.__path__, "merge_rl."):
        if info.name not in ("merge_rl.train", "merge_rl.evaluate", "merge_rl.report"):
            importlib.import_module(info.name)
    assert callable(merge_rl.train) and callable(merge_rl.evaluate)
    assert not isinstance(merge_rl.train, type(merge_rl)) and not isinstance(merge_rl.evaluate, type(merge_rl))


def test_tensorboard_logger_writes_an_events_file_that_tensorboard_reads_back(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "tb"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            "logger.backend=tensorboard",
            "logger.eval_every=0",
            "collector.total_frames=480",
            f"run_dir={run_dir}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list(run_dir.glob("events.out.tfevents.*")), sorted(p.name for p in run_dir.iterdir())
    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert {"loss_objective", "merge_rate", "episode_reward", "lr"} <= set(events.Tags()["scalars"])
    merge_rate = events.Scalars("merge_rate")
    assert [e.step for e in merge_rate] == [240, 480]  # x = env steps, as in the CSV logger
    assert all(0.0 <= e.value <= 1.0 for e in merge_rate)
    lr = compose(["experiment=smoke"]).algo.lr
    assert [e.value for e in events.Scalars("lr")] == pytest.approx([lr, lr])  # lr_schedule=constant


@pytest.mark.parametrize(
    "backend,install", [("tensorboard", "pip install tensorboard"), ("wandb", 'pip install -e ".[wandb]"')]
)
def test_a_logger_whose_package_is_missing_is_refused_with_the_pip_line(monkeypatch, backend, install):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == backend else real(name, *a))
    with pytest.raises(merge_rl.ConfigError) as info:
        compose([f"logger.backend={backend}"])
    msg = str(info.value)
    assert msg == f"logger.backend={backend} needs {backend}, which is not installed: {install}"


TIMINGS = ("collect_s.csv", "optimise_s.csv", "validate_s.csv", "wall_s.csv")


def _scalars(run_dir, up_to: int = 720):
    """The run's scalar CSVs without timings, rows up to step ``up_to`` (another test of this module
    resumes the shared smoke run for one more iteration)."""
    return {
        p.name: "".join(f"{row}\n" for row in p.read_text().split() if int(row.split(",")[0]) <= up_to)
        for p in (run_dir / "scalars").iterdir()
        if p.name not in TIMINGS
    }


def test_validation_scores_every_checkpoint_without_changing_training(smoke_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            f"run_dir={run_dir}",
            "logger.best_by=validation",
            "learner_threads=1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ours, plain = _scalars(run_dir), _scalars(smoke_run)
    validation = {k for k in ours if k.startswith("validation_")}
    assert validation == {"validation_return.csv", "validation_mean_delay_s.csv"}
    assert {k: v for k, v in ours.items() if k not in validation} == plain  # the same training, bit for bit
    scores = {int(x): float(y) for x, y in (r.split(",") for r in ours["validation_return.csv"].split())}
    assert sorted(scores) == [240, 480, 720]  # every checkpoint (checkpoint_every=1) is scored
    for ckpt in (run_dir / "checkpoints").iterdir():
        meta = Checkpoint.manifest(ckpt)["metadata"]
        assert meta["scored_by"] == "validation"
        assert meta["episode_reward"] == pytest.approx(scores[meta["counters"]["frames"]])
        per_seed = meta["validation_returns"]  # one per logger.eval_seeds seed
        assert len(per_seed) == len(compose(["experiment=smoke"]).logger.eval_seeds)
        assert sum(per_seed) / len(per_seed) == pytest.approx(meta["episode_reward"])
    best = max(scores, key=lambda step: (scores[step], step))
    assert Checkpoint.manifest(resolve_checkpoint(run_dir, "best"))["metadata"]["counters"]["frames"] == best


def test_validation_samples_the_cooperative_policy_on_the_eval_seeds_and_leaves_torch_rng_alone():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from merge_rl.models import rollout_policy
    from merge_rl.training.diagnostics import team_rewards
    from merge_rl.training.heldout import score_checkpoint

    cfg = compose(["scenario=cooperative", "env.episode_s=30", "logger.eval_seeds=[900]"])
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    before = torch.random.get_rng_state()
    first = score_checkpoint(actor, cfg)
    assert torch.equal(before, torch.random.get_rng_state())
    assert score_checkpoint(actor, cfg) == first  # the same traffic and draws every time
    env = MergeEnv(cfg.env)  # by hand: the actor's own draws, torch seeded by the seed
    try:
        env.set_seed(900)
        torch.manual_seed(900)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            rollout = env.rollout(10**7, rollout_policy(actor), break_when_any_done=True)
    finally:
        env.close()
    assert first["validation_return"] == pytest.approx(float(team_rewards(rollout).sum()))
    assert first["validation_mean_delay_s"] > 0


def test_validation_needs_the_sumo_env(tmp_path):
    from merge_rl.config import ConfigError
    from merge_rl.envs.synthetic import SyntheticMergeEnv
    from merge_rl.training.loop import train

    cfg = compose(["logger.best_by=validation", f"run_dir={tmp_path / 'run'}"])
    with pytest.raises(ConfigError, match="logger.best_by=validation"):
        train(cfg, env_fn=SyntheticMergeEnv)
    assert not (tmp_path / "run").exists()  # refused before anything is written


@pytest.mark.slow
def test_training_on_the_on_ramp_stores_its_road_and_its_checkpoint_acts_there(tmp_path):
    from merge_rl.training.checkpoints import checkpoint_config

    run_dir = tmp_path / "on_ramp"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "road=on_ramp",
            "experiment=smoke",
            "collector.total_frames=480",
            f"run_dir={run_dir}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    cfg = checkpoint_config(resolve_checkpoint(run_dir, "latest"))
    assert cfg.road.preset == cfg.env.road.preset == "on_ramp"
    policy = merge_rl.load_policy(run_dir, which="latest")
    env = MergeEnv(cfg.env)
    try:
        env.set_seed(7)
        with torch.no_grad():
            r = env.rollout(60, policy, break_when_any_done=True)
        active = r["agents", "mask"]
        assert active.sum() > 20  # AVs on the ramp and the motorway acted
        lanes = {env.road.lanes[lid].edge for lid in env.road.lanes}
        assert {"ramp", "motorway", "accel"} <= lanes
    finally:
        env.close()
