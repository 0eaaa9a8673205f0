"""merge_rl.analysis: the run-folder reader, the queue bound, the probe's readings, where the package
sits in the import graph, and that the scripts of experiments/ and benchmarks/ import it, never
each other."""

from __future__ import annotations

import ast
import importlib.util
import math
import subprocess
import sys
import types
from pathlib import Path

import pytest

from merge_rl.analysis import runs

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted([*(ROOT / "experiments").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")])


def _script(folder: str, name: str):
    spec = importlib.util.spec_from_file_location(f"{folder}_{name}", ROOT / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_run(run: Path, scalars: dict[str, list[tuple[float, float]]]) -> None:
    for name, rows in scalars.items():
        f = run / "scalars" / f"{name}.csv"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("".join(f"{s:g},{v!r}\n" for s, v in rows))


def test_the_run_reader_reads_every_scalar_in_logging_order(tmp_path):
    run = tmp_path / "run"
    logged = {
        "wall_s": [(2048, 60.5), (4096, 121.0), (6144, 180.25)],
        "optimise_s": [(2048, 9.0), (4096, 5.0), (6144, 4.0)],
        "eval/mean_delay_s": [(4096, 31.5)],  # a nested name, as resume truncates them
    }
    _write_run(run, logged)
    assert runs.read_scalars(run) == {k: [(float(s), v) for s, v in rows] for k, rows in logged.items()}
    assert runs.scalar(run, "wall_s") == [(2048.0, 60.5), (4096.0, 121.0), (6144.0, 180.25)]
    assert runs.values(run, "optimise_s") == [9.0, 5.0, 4.0]
    assert runs.phase_median(run, "optimise_s") == 4.5  # the first iteration (worker start) left out
    # what the run never logged: empty, not an error
    assert runs.scalar(run, "entropy") == [] and math.isnan(runs.phase_median(run, "collect_s"))
    assert runs.read_scalars(tmp_path / "none") == {} and runs.latest_frames(tmp_path / "none") == 0


def test_the_run_reader_counts_checkpoints_in_training_order(tmp_path):
    from torch import nn
    from torchrl.checkpoint import Checkpoint, CheckpointRotation

    rotation = CheckpointRotation(tmp_path / "run" / "checkpoints", keep_last=10)
    for frames in (4096, 2048, 6144):
        rotation.save(Checkpoint(model=nn.Linear(1, 1)), step=frames, metadata={"counters": {"frames": frames}})
    found = runs.checkpoints(tmp_path / "run")
    assert [f for f, _ in found] == [2048, 4096, 6144]
    assert [runs.checkpoint_frames(p) for _, p in found] == [2048, 4096, 6144]
    assert runs.latest_frames(tmp_path / "run") == 6144


def test_the_results_reader_joins_evaluation_files(tmp_path):
    head = "policy,demand,seed,mean_delay_s\n"
    (tmp_path / "a.csv").write_text(head + "lc2013,high,1000,20.5\n")
    (tmp_path / "b.csv").write_text(head + "trained_sampled,high,1000,18.0\ntrained_sampled,high,1001,19.0\n")
    rows = runs.read_results([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert [r["policy"] for r in rows] == ["lc2013", "trained_sampled", "trained_sampled"]
    assert rows[0] == {"policy": "lc2013", "demand": "high", "seed": "1000", "mean_delay_s": "20.5"}


def test_the_queue_bound_and_the_capacity_it_needs():
    from merge_rl.analysis.bounds import capacity_for, queue_delay

    # three vehicles 1 s apart into a 1,800 veh/h (2 s) server, 10 s away: queued 0, 1 and 2 s
    assert queue_delay([0.0, 1.0, 2.0], 1800.0, 10.0, 300.0) == 1.0
    assert queue_delay([], 1800.0, 10.0, 300.0) == 0.0
    need = capacity_for(0.5, [[0.0, 1.0, 2.0]], 10.0, 300.0, low=1800.0)
    assert abs(queue_delay([0.0, 1.0, 2.0], need, 10.0, 300.0) - 0.5) < 1e-6
    assert capacity_for(5.0, [[0.0, 1.0, 2.0]], 10.0, 300.0, low=1800.0) == 1800.0  # already below: the low end


def test_the_probe_reads_right_lane_requests_and_cooperative_actions():
    import torch

    from merge_rl.analysis.probes import behaviour_row, cooperative, right_lane

    probs = torch.tensor([[0.1, 0.6, 0.2, 0.1], [0.4, 0.3, 0.2, 0.1], [0.25, 0.25, 0.25, 0.25]])
    data = {
        "ending": torch.tensor([True, True, False]),
        "merge_legal": torch.tensor([True, False, True]),
        "distance": torch.tensor([20.0, 80.0, 200.0]),
        "probs": probs,
        "entropy": torch.tensor([1.0, 1.1, 1.386]),
        "broadcast": None,
        "length_m": 300.0,
    }
    p, h, d = right_lane(data)  # a legal request on an ending lane only
    assert p.tolist() == [pytest.approx(0.6)] and h.tolist() == [1.0] and d.tolist() == [20.0]
    c = cooperative(data)
    assert c["p_merge"].tolist() == pytest.approx([0.7, 0.4, 0.5]) and c["p_ease"].tolist() == pytest.approx(
        [0.3, 0.3, 0.5]
    )
    row = behaviour_row(c)
    assert row["p_merge_0_50"] == pytest.approx(0.7) and row["p_merge_50_150"] == pytest.approx(0.4)
    assert math.isnan(row["p_merge_150_inf"]) and row["p_ease_continuing"] == pytest.approx(0.5)


def test_nothing_else_in_the_package_imports_the_analyses():
    """The analyses sit above the evaluation and training: no arrow runs from the package to them."""
    from test_imports import import_graph

    graph = import_graph()
    assert "merge_rl.analysis.runs" in graph
    up = {
        (m, t)
        for m, targets in graph.items()
        if not m.startswith("merge_rl.analysis")
        for t in targets
        if t.startswith("merge_rl.analysis")
    }
    assert not up, sorted(up)


def test_the_light_analyses_and_the_capacity_measurement_import_without_torch():
    code = (
        "import sys, importlib.util\n"
        "import merge_rl.analysis, merge_rl.analysis.runs, merge_rl.analysis.bounds\n"
        "import merge_rl.analysis.capacity, merge_rl.analysis.rules\n"
        f"spec = importlib.util.spec_from_file_location('capacity', {str(ROOT / 'experiments' / 'bottleneck_capacity.py')!r})\n"
        "spec.loader.exec_module(importlib.util.module_from_spec(spec))\n"
        "from merge_rl.envs.sumo_session import SumoOptions, sumo_command\n"
        "heavy = sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_the_capacity_measurement_starts_sumo_with_the_envs_command_line(tmp_path):
    from merge_rl.config import EnvConfig, RoadConfig
    from merge_rl.envs import MergeEnv

    capacity = _script("experiments", "bottleneck_capacity")
    ec = EnvConfig(road=RoadConfig(preset="lane_drop"))
    started = []
    capacity._start_sumo(
        types.SimpleNamespace(start=started.append), ec.road_model, tmp_path / "r.xml", tmp_path / "a.xml", ec, 7
    )
    env = MergeEnv(ec)
    try:
        command = env._ensure_session().command  # what the env's episodes start SUMO with, before routes and seed
    finally:
        env.close()
    routes = ["--route-files", str(tmp_path / "r.xml"), "--additional-files", str(tmp_path / "a.xml")]
    assert started == [[*command, *routes, "--seed", "7"]]


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_the_scripts_import_the_library_never_each_other():
    names = {p.stem for p in SCRIPTS}
    for path in SCRIPTS:
        text = path.read_text()
        assert "sys.path" not in text and "spec_from_file_location" not in text, path.relative_to(ROOT)
        assert not _imports(path) & names, (path.relative_to(ROOT), sorted(_imports(path) & names))
    users = {
        p.relative_to(ROOT).as_posix() for p in SCRIPTS if any(m.startswith("merge_rl.analysis") for m in _imports(p))
    }
    assert {"benchmarks/headroom.py", "experiments/fair_comparison.py", "experiments/delay_bound.py"} <= users


def test_paired_against_labels_runs_and_pairs_by_seed(tmp_path):
    paired = _script("experiments", "paired_against")
    header = "policy,demand,seed,mean_delay_s\n"
    rules, run = tmp_path / "rules.csv", tmp_path / "run.csv"
    rules.write_text(
        header + "".join(f"always_merge,medium,{s},{10 + s}\nzipper,medium,{s},{9 + s}\n" for s in range(3))
    )
    run.write_text(header + "".join(f"trained_sampled,medium,{s},{10.5 + s}\n" for s in range(3)))
    rows = paired.load([str(rules), f"{run}=poca_s0"])
    assert {r["policy"] for r in rows} == {"always_merge", "zipper", "poca_s0"}
    text = paired.table(rows, "always_merge", ["medium"])
    assert "| medium | zipper | 3 | 10.00 | 11.00 | 0.909 | -1.00 (" in text
    assert "| medium | poca_s0 | 3 | 11.50 | 11.00 | 1.045 | +0.50 (" in text
    with pytest.raises(SystemExit, match="reference"):
        paired.table(rows, "lc2013", ["medium"])
    both = tmp_path / "both.csv"
    both.write_text(header + "trained,medium,0,10\ntrained_sampled,medium,0,11\n")
    with pytest.raises(SystemExit, match="one trained policy per labelled file"):
        paired.load([f"{both}=poca"])
    with pytest.raises(SystemExit, match="no results file"):
        paired.load([str(tmp_path / "missing.csv")])
    suite = tmp_path / "suite.csv"
    suite.write_text(
        "road,policy,seed,mean_delay_s\n"
        + "".join(f"on_ramp,lc2013,{s},{2 + s}\non_ramp,zipper,{s},{1 + s}\n" for s in range(2))
    )
    by_road = paired.table(paired.load([str(suite)], "road"), "lc2013", ["on_ramp"], "road")
    assert (
        by_road.startswith("| road | policy |") and "| on_ramp | zipper | 2 | 1.50 | 2.50 | 0.600 | -1.00 (" in by_road
    )
    with pytest.raises(SystemExit, match="no column 'road'"):
        paired.load([str(rules)], "road")


def test_distil_rule_writes_a_checkpoint_whose_policy_is_the_rule_softened(tmp_path, capsys):
    from merge_rl.training.policy import load_policy

    distil = _script("experiments", "distil_rule")
    out = tmp_path / "zipper"
    overrides = ["experiment=cooperative", "env.av_lane_changes=sumo_merges", "env.episode_s=90"]
    distil.main([str(out), "--seeds", "0", "--epochs", "150", "--p", "0.9", *overrides])
    line = capsys.readouterr().out
    p_choice = float(line.split("mean P(the rule's action) ")[1].split()[0])
    assert 0.6 < p_choice < 0.97  # the rule's lane intent, softened towards --p
    actor = load_policy(out, greedy=True)  # a checkpoint that the policy loader (and init=) reads
    assert any(p.abs().sum() > 0 for p in actor.parameters())
    with pytest.raises(SystemExit, match="exists"):
        distil.main([str(out), *overrides])
    with pytest.raises(SystemExit, match="--p"):
        distil.main([str(tmp_path / "other"), "--p", "0.3", *overrides])
