"""Scale-out: Hydra launchers for sweeps, ``merge_rl.report`` over a sweep, ``collector=ray``.

The Ray tests start a local Ray cluster of 2 CPUs with 2 remote collectors (one SUMO each) through
TorchRL's ``RayCollector``; the launcher tests run real smoke trainings through Hydra's joblib
and Ray launchers. All need the ``[distributed]`` extra, which ``make test`` installs.
"""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.checkpoint import Checkpoint

import merge_rl
from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.envs import MergeEnv
from merge_rl.evaluation.report import report
from merge_rl.objectives import build_learner
from merge_rl.training.checkpoints import resolve_checkpoint
from merge_rl.training.collection import batches, worker_failure

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.distributed

RAY_SMOKE = ["experiment=smoke", "collector=ray", "collector.ray_num_cpus=2", "collector.workers=2"]
TRAIN = [sys.executable, "-m", "merge_rl.train"]


def _raylets() -> list[int]:
    """Ray node processes still alive on this machine."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and b"raylet" in (proc / "cmdline").read_bytes().split(b"\0")[0]:
                pids.append(int(proc.name))
        except OSError:
            pass
    return pids


def _wait_no_raylet(timeout: float = 20.0) -> list[int]:
    deadline = time.time() + timeout
    while _raylets() and time.time() < deadline:
        time.sleep(0.5)
    return _raylets()


# --------------------------------------------------------------------------------------------
# config
# --------------------------------------------------------------------------------------------
def test_collector_ray_without_ray_says_how_to_install(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ConfigError, match=r'pip install -e "\.\[distributed\]"'):
        compose(["collector=ray"])
    compose([])  # the local collector does not need Ray


@pytest.mark.parametrize(
    "override,expected",
    [
        (["collector.frames_per_batch=241"], "collector.frames_per_batch must be a multiple of collector.workers=2"),
        (
            ["collector.ray_num_cpus=1"],
            "collector.ray_num_cpus must be >= collector.workers x collector.cpus_per_worker = 2",
        ),
        (["collector.cpus_per_worker=0"], "collector.cpus_per_worker must be > 0"),
    ],
)
def test_bad_ray_collector_values_are_refused(override, expected):
    with pytest.raises(ConfigError, match=re.escape(expected)):
        compose(["collector=ray", *override])


def test_more_ray_collectors_than_this_machines_cpus_are_refused_in_one_line_before_ray_starts():
    from merge_rl.limits import machine_cpus

    workers, before = machine_cpus() + 1, set(_raylets())
    proc = subprocess.run(
        [
            *TRAIN,
            "experiment=smoke",
            "collector=ray",
            f"collector.workers={workers}",
            f"collector.frames_per_batch={120 * workers}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = proc.stderr.strip()
    assert "\n" not in line and line.startswith(
        "merge_rl: error: collector.workers x collector.cpus_per_worker = "
        f"{workers} x 1 = {workers} CPUs do not fit this machine's "
    ), line
    assert "fractional collector.cpus_per_worker=" in line, line
    assert set(_raylets()) <= before  # refused by the config check: no Ray was started


def test_remote_collectors_that_the_running_ray_cannot_hold_are_refused_instead_of_waiting():
    """Ray already running in this process (a notebook's ray.init) with 1 CPU: RayCollector would
    queue the second remote collector for ever; the fit check refuses before any of them starts."""
    cfg = compose(["experiment=smoke", "collector=ray", "collector.workers=2"])  # 2 x 1 CPU
    ray.init(num_cpus=1, include_dashboard=False)
    try:
        actor, _ = build_learner(cfg, MergeEnv(cfg.env))
        stream = batches(cfg, actor, {"iteration": 0, "frames": 0})
        with pytest.raises(ConfigError) as info:
            next(stream)
        msg = str(info.value)
        assert msg == (
            "collector.workers x collector.cpus_per_worker = 2 x 1 = 2 CPUs do not fit the Ray "
            "cluster's 1 CPUs: lower collector.workers to 1, or share CPUs with a fractional "
            "collector.cpus_per_worker=0.5"
        ), msg
        assert _remote_collector_pids() == []
        assert ray.is_initialized()  # not ours to shut down
    finally:
        ray.shutdown()
    assert _wait_no_raylet() == []


def test_fractional_cpus_per_worker_run_two_remote_collectors_on_one_cpu():
    cfg = compose(
        [
            "experiment=smoke",
            "collector=ray",
            "collector.ray_num_cpus=1",
            "collector.workers=2",
            "collector.cpus_per_worker=0.5",
        ]
    )
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    stream = batches(cfg, actor, {"iteration": 0, "frames": 0})
    try:
        batch = next(stream)
        assert ray.cluster_resources()["CPU"] == 1.0
        assert len(_remote_collector_pids()) == 2
    finally:
        stream.close()
    assert batch.shape == (2, 120) and batch.get(("agents", "mask")).any()  # one row per remote collector
    assert not ray.is_initialized()
    assert _wait_no_raylet() == []


def test_a_dead_ray_actor_counts_as_a_worker_failure():
    from ray.exceptions import RayActorError

    assert worker_failure(RayActorError()) is not None
    assert worker_failure(RuntimeError("something else")) is None
    assert worker_failure(RuntimeError("process failed with exit code -9.")) is not None


# --------------------------------------------------------------------------------------------
# collector=ray
# --------------------------------------------------------------------------------------------
def _log_prob(actor, batch):
    mask = batch.get(("agents", "mask"))
    with torch.no_grad():
        lp = actor.get_dist(batch.clone()).log_prob(batch.get(("agents", "action")))
    return lp[mask], batch.get(("agents", "action_log_prob"))[mask]


def test_ray_collectors_follow_the_learner_weights_and_ray_shuts_down():
    cfg = compose(RAY_SMOKE)
    torch.manual_seed(0)
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    counters = {"iteration": 0, "frames": 0}
    stream = batches(cfg, actor, counters)
    try:
        first = next(stream)
        assert first.shape == (2, 120)  # one row per remote collector (one SUMO each)
        assert first.get(("agents", "mask")).any()
        ours, theirs = _log_prob(actor, first)
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)  # they ran our initial weights
        with torch.no_grad():  # what an optimisation step does: new weights, in place
            for p in actor.parameters():
                p.add_(torch.randn_like(p) * 0.3)
        counters.update(iteration=1, frames=240)
        second = next(stream)  # weights are pushed before the next batch is collected
        ours, theirs = _log_prob(actor, second)
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)
        assert not torch.equal(first.get(("agents", "ego")), second.get(("agents", "ego")))
    finally:
        stream.close()
    assert not ray.is_initialized()
    assert _wait_no_raylet() == []


def _remote_collector_pids() -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::_RemoteCollector"):
                pids.append(int(proc.name))
        except OSError:
            pass
    return pids


def test_a_killed_ray_collector_is_replaced_with_on_worker_failure_restart():
    cfg = compose(
        [*RAY_SMOKE, "collector.on_worker_failure=restart", "collector.max_restarts=1", "collector.total_frames=1200"]
    )
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    counters, messages = {"iteration": 0, "frames": 0}, []
    stream = batches(cfg, actor, counters, on_restart=messages.append)
    try:
        for batch in stream:
            if counters["iteration"] == 0:
                pids = _remote_collector_pids()
                assert len(pids) == 2, pids
                os.kill(pids[0], signal.SIGKILL)
            counters["iteration"] += 1
            counters["frames"] += batch.numel()
    finally:
        stream.close()
    assert counters["frames"] == 1200  # every batch trained; the one in progress was collected again
    assert len(messages) == 1 and "restart 1 of 1" in messages[0] and "died" in messages[0]
    assert not ray.is_initialized()
    assert _wait_no_raylet() == []


def test_smoke_training_with_collector_ray_learns_and_shuts_ray_down(tmp_path):
    out = merge_rl.train([*RAY_SMOKE, f"run_dir={tmp_path}"])
    assert not ray.is_initialized()
    assert _wait_no_raylet() == []
    rows = (tmp_path / "scalars" / "loss_objective.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [240, 480, 720]
    assert out["final"]["merge_rate"] >= 0 and (tmp_path / "scalars" / "eval_mean_travel_time_s.csv").is_file()
    first, last = sorted((tmp_path / "checkpoints").iterdir())[0], resolve_checkpoint(tmp_path, "latest")
    assert Checkpoint.manifest(last)["metadata"]["counters"] == {"iteration": 3, "frames": 720}
    p0 = merge_rl.load_policy(first).state_dict()
    p1 = merge_rl.load_policy(last).state_dict()
    assert any(not torch.equal(p0[k], p1[k]) for k in p0)  # the parameters moved between checkpoints


@pytest.mark.slow
def test_collector_address_joins_a_running_cluster_and_leaves_it_running(tmp_path):
    ray_cli = str(Path(sys.executable).parent / "ray")
    start = subprocess.run(
        [ray_cli, "start", "--head", "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        cluster = _raylets()
        assert cluster
        merge_rl.train(
            [
                "experiment=smoke",
                "collector=ray",
                "collector.address=auto",
                "logger.eval_every=0",
                f"run_dir={tmp_path}",
            ]
        )
        assert Checkpoint.manifest(resolve_checkpoint(tmp_path, "latest"))["metadata"]["counters"]["frames"] == 720
        assert not ray.is_initialized()  # this process disconnected ...
        assert set(cluster) <= set(_raylets())  # ... and the cluster it joined still runs
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, timeout=120)
    assert _wait_no_raylet() == []


# --------------------------------------------------------------------------------------------
# Hydra launchers and the sweep report
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "launcher,target",
    [
        ("joblib", "JoblibLauncher"),
        ("slurm", "SlurmLauncher"),
        ("submitit_local", "LocalLauncher"),
        ("ray", "RayLauncher"),
        ("ray_cluster", "RayLauncher"),
    ],
)
def test_launcher_configs_are_selectable_by_name(launcher, target):
    proc = subprocess.run(
        [*TRAIN, f"hydra/launcher={launcher}", "--cfg", "hydra", "-p", "hydra.launcher"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert target in proc.stdout


@pytest.mark.slow
def test_joblib_multirun_of_two_smoke_jobs_and_report(tmp_path):
    """The default collector (2 worker processes per job) inside joblib's loky workers."""
    sweep = tmp_path / "sweep"
    proc = subprocess.run(
        [
            *TRAIN,
            "-m",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
            "experiment=smoke",
            "seed=0,1",
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert [p.name for p in runs] == ["0", "1"]
    for run in runs:
        assert Checkpoint.manifest(resolve_checkpoint(run, "latest"))["metadata"]["counters"]["frames"] == 720
        assert OmegaConf.load(run / "config.yaml").collector.workers == 2  # the default collector ran
    rep = subprocess.run(
        [sys.executable, "-m", "merge_rl.report", str(sweep)], capture_output=True, text=True, timeout=120
    )
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "| all runs | 2 | 0 1 |" in rep.stdout
    assert (sweep / "report.md").read_text().count("| all runs | 2 |") == 1
    assert "eval_mean_travel_time_s_mean" in (sweep / "report.csv").read_text()
    assert (sweep / "learning_curves.png").stat().st_size > 1000


@pytest.mark.slow
def test_submitit_local_multirun_with_the_default_collector(tmp_path):
    sweep = tmp_path / "sweep"
    proc = subprocess.run(
        [
            *TRAIN,
            "-m",
            "hydra/launcher=submitit_local",
            "experiment=smoke",
            "logger.eval_every=0",
            "seed=0,1",
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and p.name.isdigit())
    assert [p.name for p in runs] == ["0", "1"]
    for run in runs:
        assert Checkpoint.manifest(resolve_checkpoint(run, "latest"))["metadata"]["counters"]["frames"] == 720
        assert OmegaConf.load(run / "config.yaml").collector.workers == 2  # the default collector ran


@pytest.mark.slow
def test_ray_launcher_runs_a_sweep_on_a_local_ray(tmp_path):
    sweep = tmp_path / "sweep"
    proc = subprocess.run(
        [
            *TRAIN,
            "-m",
            "hydra/launcher=ray",
            "+hydra.launcher.ray.init.num_cpus=2",
            "+hydra.launcher.ray.init.include_dashboard=false",
            "+hydra.launcher.ray.remote.num_cpus=1",
            "experiment=smoke",
            "logger.eval_every=0",
            "algo=poca,ippo",
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = report(sweep)
    assert sorted(r["config"] for r in rows) == ["algo.name=ippo", "algo.name=poca"]
    for run in (sweep / "0", sweep / "1"):
        assert OmegaConf.load(run / "config.yaml").collector.workers == 2  # the default collector ran
    assert all(r["n"] == 1 for r in rows)
