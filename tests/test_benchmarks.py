"""The plumbing of the speed benchmarks (benchmarks/) and the research analyses (experiments/) on a
tiny budget (CI runs these, not the measurements themselves)."""

import csv
import importlib.util
import json
import statistics
import subprocess
import sys
import types
from pathlib import Path

import pytest

from merge_rl.composition import compose

ROOT = Path(__file__).resolve().parents[1]


def script(folder: str, name: str):
    """``<folder>/<name>.py`` imported as a module (the scripts are no package)."""
    spec = importlib.util.spec_from_file_location(f"{folder}_{name}", ROOT / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


TINY = [
    "collector.workers=1",
    "collector.frames_per_batch=64",
    "algo.minibatch_size=32",
    "env.episode_s=30",
    "model.hidden=16",
    "model.heads=2",
]


def test_training_throughput_measures_all_three_variants(tmp_path):
    out = tmp_path / "throughput.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "training_throughput.py"),
            "--regimes",
            "default",
            "--steps",
            "64",
            "--iterations",
            "1",
            "--json",
            str(out),
            "--overrides",
            *TINY,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())["default"]
    for variant in ("env", "env_eval", "collect", "collect_free", "train"):
        assert result[variant]["steps_per_s"] > 0
    # the collector with the reference's random draw instead of the actor: the ceiling of collect
    assert (
        abs(result["collect_free_ratio"] - result["collect_free"]["steps_per_s"] / result["env"]["steps_per_s"]) < 1e-9
    )
    assert result["collect"]["workers"] == 1
    # the reference is the workers' env (with the collector's exploring holds), env_eval the evaluation's
    assert result["env"]["merge_hold_share"] == compose(TINY).collector.merge_hold_share > 0
    assert result["env_eval"]["merge_hold_share"] == 0
    assert (
        abs(result["train_ratio_eval_env"] - result["train"]["steps_per_s"] / result["env_eval"]["steps_per_s"]) < 1e-9
    )
    assert 0 < result["train"]["optimise_share"] < 1
    # the ratios are the measured rates' quotients, nothing else
    assert abs(result["train_ratio"] - result["train"]["steps_per_s"] / result["env"]["steps_per_s"]) < 1e-9
    # W = 1 here: the parallel ceiling is one more env process measured alone
    assert result["env_parallel"]["processes"] == 1 and len(result["env_parallel"]["per_process"]) == 1
    assert abs(result["parallel_ceiling"] - result["env_parallel"]["steps_per_s"] / result["env"]["steps_per_s"]) < 1e-9
    # the concurrent reference: collection, free collection and full training against it
    concurrent = result["env_parallel"]["steps_per_s"]
    for key, variant in (("collect", "collect"), ("collect_free", "collect_free"), ("train", "train")):
        assert abs(result[f"{key}_vs_concurrent"] - result[variant]["steps_per_s"] / concurrent) < 1e-9
    # W in-process collectors at once: between the concurrent reference and the multi-process collector
    single = result["collect_free_concurrent"]
    assert single["processes"] == 1 and single["steps_per_s"] > 0
    assert abs(result["bookkeeping_vs_concurrent"] - single["steps_per_s"] / concurrent) < 1e-9
    assert abs(result["multisync_vs_in_process"] - result["collect_free"]["steps_per_s"] / single["steps_per_s"]) < 1e-9
    assert "| default |" in proc.stdout


def test_training_throughput_rounds_report_medians(tmp_path, monkeypatch):
    """``--rounds``: every variant measured in each round, each number the median over the rounds.
    The measuring processes are replaced by canned rates (round r reports r + 1 times a per-variant
    rate); the real processes are exercised by the test above."""
    module = script("benchmarks", "training_throughput")
    median_of = module.median_of

    rounds = [
        {"env": {"steps_per_s": v, "processes": 2, "per_process": [v]}, "train_ratio": v / 10, "note": "x"}
        for v in (3.0, 1.0, 2.0)
    ]
    m = median_of(rounds)
    assert m["env"]["steps_per_s"] == 2.0 and m["env"]["processes"] == 2 and m["train_ratio"] == 0.2
    assert m["env"]["per_process"] == [3.0] and m["note"] == "x"  # not numbers: the first round's

    factor = {"env": 10.0, "env_eval": 12.0, "collect_free_single": 4.0, "collect_free": 7.0, "collect": 6.0}
    factor["train"] = 3.0
    calls: list[str] = []
    real_run = module.subprocess.run

    class Measured:
        """A measuring process: in round r it reports (r + 1) x the variant's factor."""

        def __init__(self, cmd, **_):
            variant = cmd[cmd.index("--variant") + 1]
            calls.append(variant)
            rate = factor[variant] * (1 + (calls.count("env") - 1) // 2)  # a round opens with two env runs
            out = {"steps_per_s": rate, "agents_per_step": 3.0, "merge_hold_share": 0.1, "workers": 2}
            self.returncode, self.stderr = 0, ""
            self.stdout = json.dumps({**out, "optimise_share": 0.5} if variant == "train" else out)

        def communicate(self):
            return self.stdout, self.stderr

    def run(cmd, **kw):
        return Measured(cmd) if "--variant" in cmd else real_run(cmd, **kw)

    fake = types.SimpleNamespace(run=run, Popen=Measured, PIPE=module.subprocess.PIPE)
    monkeypatch.setattr(module, "subprocess", fake)
    out = tmp_path / "throughput.json"
    lever = ["--candidate", "learner_threads=1"]
    module.main(["--regimes", "default", "--rounds", "3", "--json", str(out), *lever, "--overrides", *TINY])
    result = json.loads(out.read_text())["default"]
    assert len(result["rounds"]) == 3 and calls.count("train") == 6  # every variant in every round, twice
    candidate = result["candidate"]  # the same measurements with the lever's overrides
    assert candidate["overrides"] == ["learner_threads=1"]
    assert candidate["train_ratio"] == statistics.median(r["candidate"]["train_ratio"] for r in result["rounds"])
    per_round = [r["collect"]["steps_per_s"] for r in result["rounds"]]
    assert per_round == [6.0, 12.0, 18.0] and result["collect"]["steps_per_s"] == 12.0
    ratios = sorted(r["collect_ratio"] for r in result["rounds"])
    assert result["collect_ratio"] == ratios[1]  # a ratio's median is the median of the rounds' ratios
    for r in result["rounds"]:  # each round's ratio from that round's own measurements
        assert abs(r["train_ratio"] - r["train"]["steps_per_s"] / (2 * r["env"]["steps_per_s"])) < 1e-9


def test_training_throughput_baseline_variants_import_the_other_checkouts_package(tmp_path):
    """``--baseline ROOT``: a variant's process finds ROOT's ``merge_rl`` ahead of the installed one."""
    (tmp_path / "merge_rl").mkdir()
    (tmp_path / "merge_rl" / "__init__.py").write_text("")
    env = script("benchmarks", "training_throughput")._with_code(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-c", "import merge_rl; print(merge_rl.__file__)"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path.parent,
    )
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == tmp_path / "merge_rl" / "__init__.py"


def test_bottleneck_capacity_measures_a_positive_capacity(tmp_path):
    out = tmp_path / "capacity.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "bottleneck_capacity.py"),
            "--seeds",
            "1",
            "--warmup-s",
            "60",
            "--window-s",
            "60",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["capacity_vph"]["mean"] > 0 and result["capacity_vph"]["n"] == 1
    assert set(result["suggested_levels_vph"]) == {"0.8x", "1.0x", "1.2x"}
    assert all(v % 10 == 0 for v in result["suggested_levels_vph"].values())
    assert set(result["cases"]) == {"merge", "continuing_lane_only"}
    assert result["cases"]["continuing_lane_only"]["rate_vph"]["mean"] > 0
    assert isinstance(result["queue_stands"], bool)
    assert "| merge |" in proc.stdout


def test_rule_sweep_scores_a_tiny_grid(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "rule_sweep.py"),
            "--seeds",
            "2000",
            "--demand",
            "high",
            "--rules",
            "zipper",
            "--zipper-m",
            "50",
            "100",
            "--overrides",
            "env.episode_s=60",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "rule_sweep.json").read_text())
    assert result["config"]["seeds"] == [2000] and result["config"]["demand"] == ["high"]
    assert result["config"]["episode_s"] == 60 and result["config"]["av_share"] == 0.6
    assert set(result["rules"]) == {"zipper"}
    zipper = result["rules"]["zipper"]
    assert zipper["params"] == ["zipper_m"] and zipper["default"] == {"zipper_m": 100.0}
    assert [s["params"] for s in zipper["settings"]] == [{"zipper_m": 50.0}, {"zipper_m": 100.0}]
    for s in zipper["settings"]:
        level = s["levels"]["high"]
        assert level["n"] == 1 and level["mean_delay_s"] >= 0 and level["throughput_vph"] > 0
        assert s["criterion_delay_s"] == level["mean_delay_s"]  # one level, one seed
    best = zipper["best"]
    assert best["criterion_delay_s"] == min(s["criterion_delay_s"] for s in zipper["settings"])
    assert best["overrides"] == [f"rules.zipper_m={best['params']['zipper_m']:g}"]
    assert result["best_overrides"] == best["overrides"]
    assert zipper["default_criterion_delay_s"] is not None and "minus_default_s" in best
    md = (tmp_path / "rule_sweep.md").read_text()
    assert "### zipper" in md and "| zipper_m |" in md and "best: zipper_m=" in md


def test_policy_latency_times_both_policies_on_the_same_states(tmp_path):
    out = tmp_path / "latency.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "policy_latency.py"),
            "--regimes",
            "default",
            "--states",
            "20",
            "--repeats",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())["default"]
    assert r["states"] == 20 and r["actor_ms"] > 0 and r["lean_ms"] > 0 and r["net_ms"] > 0
    assert abs(r["actor_over_lean"] - r["actor_ms"] / r["lean_ms"]) < 1e-9
    assert r["rollout_net_ms"] > 0 and abs(r["net_over_rollout_net"] - r["net_ms"] / r["rollout_net_ms"]) < 1e-9
    assert r["states_with_a_choice"] == 0 or r["decide_ms"] > 0 and r["decide_numpy_ms"] > 0
    assert "| default |" in proc.stdout


def test_delay_bound_queue_and_capacity_for_the_bar(tmp_path):
    from merge_rl.analysis.bounds import capacity_for, queue_delay

    # three vehicles 1 s apart into a 1,800 veh/h (2 s) server, 10 s away: queued 0, 1 and 2 s
    assert queue_delay([0.0, 1.0, 2.0], 1800.0, 10.0, 300.0) == 1.0
    # at the horizon, delay so far: the third is still queued at t = 13.5 (arrived 12, served at 14)
    assert queue_delay([0.0, 1.0, 2.0], 1800.0, 10.0, 13.5) == (0 + 1 + 1.5) / 3
    need = capacity_for(0.5, [[0.0, 1.0, 2.0]], 10.0, 300.0, low=1800.0)
    assert abs(queue_delay([0.0, 1.0, 2.0], need, 10.0, 300.0) - 0.5) < 1e-6
    out = tmp_path / "bound.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "delay_bound.py"), "--seeds", "1000", "1001", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    levels = json.loads(out.read_text())["levels"]
    high = levels["high"]["queue_delay_s"]
    assert high["2400"] > high["2521"] > high["2800"] >= 0  # more capacity, less queue


def test_cooperative_bar_pairs_the_trained_policy_with_the_best_rule(tmp_path):
    check = script("experiments", "cooperative_bar").check

    def row(policy, seed, delay, throughput=2000.0, brakes=0.0):
        return {
            "policy": policy,
            "demand": "high",
            "seed": str(seed),
            "mean_delay_s": str(delay),
            "throughput_vph": str(throughput),
            "collisions": "0",
            "emergency_brakes": str(brakes),
        }

    rows = [row("lc2013", s, d) for s, d in [(1, 20.0), (2, 18.0), (3, 22.0)]]
    rows += [row("zipper", s, d) for s, d in [(1, 21.0), (2, 19.0), (3, 23.0)]]
    rows += [row("trained_sampled", s, d) for s, d in [(1, 16.0), (2, 15.0), (3, 18.0)]]
    r = check(rows, "trained_sampled", "high", 0.9)
    assert r["best_rule"] == "lc2013" and r["seeds"] == 3
    assert abs(r["ratio"] - (49 / 3) / 20.0) < 1e-9 and abs(r["paired_diff_s"] - (-11 / 3)) < 1e-9
    assert r["paired_diff_ci95"][1] < 0 and r["met"]
    rows[-1] = row("trained_sampled", 3, 18.0, brakes=1.0)  # one more emergency brake than the best rule
    assert not check(rows, "trained_sampled", "high", 0.9)["met"]


def test_cooperative_behaviour_reads_the_policy_by_lane_and_distance(tmp_path):
    run = tmp_path / "run"
    train = subprocess.run(
        [
            sys.executable,
            "-m",
            "merge_rl.train",
            "experiment=smoke",
            "scenario=cooperative",
            "collector.merge_hold_share=0",
            "collector.workers=1",
            "collector.frames_per_batch=60",
            "collector.total_frames=60",
            "algo.minibatch_size=60",
            "env.episode_s=60",
            "env.merge_broadcast_m=150",
            f"run_dir={run}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )  # trains with the broadcast feature, too
    assert train.returncode == 0, train.stderr[-3000:]
    out = tmp_path / "behaviour.md"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "cooperative_behaviour.py"),
            str(run),
            "--seeds",
            "1000",
            "--demand",
            "low",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = out.read_text()
    main_table, broadcast = text.split("\n\n")[1:3]  # after the header line
    assert "merge area's mean speed" in broadcast and len(broadcast.splitlines()) > 2  # every AV enters 300 m up
    for row in broadcast.splitlines()[2:]:
        _, band, n, p_ease = (c.strip() for c in row.split("|")[1:-1])
        assert int(n) > 0 and 0 <= float(p_ease) <= 1
    rows = [
        line.split("|")[1:-1]
        for line in main_table.splitlines()
        if line.startswith("| ending") or line.startswith("| continuing")
    ]
    assert {r[0].strip() for r in rows} == {"ending", "continuing"}
    for lane, _, n, p_merge, p_ease, entropy in rows:
        assert int(n) > 0 and 0 <= float(p_ease) <= 1 and 0 <= float(entropy) <= 1.39
        assert (p_merge.strip() == "-") == (lane.strip() == "continuing")


def test_profile_update_times_a_saved_batch_with_and_without_a_model_override(tmp_path):
    # its regimes are training_throughput's, restated (a script imports no other script)
    assert script("benchmarks", "profile_update").REGIMES == script("benchmarks", "training_throughput").REGIMES
    batch = tmp_path / "batch.pt"
    profile = str(ROOT / "benchmarks" / "profile_update.py")
    proc = subprocess.run(
        [sys.executable, profile, "collect", "--regime", "default", "--out", str(batch), "--overrides", *TINY],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "saved" in proc.stdout and batch.exists()
    for extra in ([], ["--overrides", "model.neighbour_hidden=4"]):
        proc = subprocess.run(
            [sys.executable, profile, "time", str(batch), "--repeats", "1", *extra],
            capture_output=True,
            text=True,
            timeout=600,
            cwd=ROOT,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        timed = [line for line in proc.stdout.splitlines() if line.startswith("{")]
        assert len(timed) == 1 and "'cpu_s'" in timed[0] and "'optimise_s'" in timed[0]
    side = tmp_path / "side_by_side.json"  # against a baseline checkout (here: this one), alternately
    proc = subprocess.run(
        [sys.executable, profile, "time", str(batch), "--repeats", "1", "--baseline", str(ROOT), "--json", str(side)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads(side.read_text())["rounds"]
    assert row["baseline"]["loss"] == row["candidate"]["loss"] and row["cpu_ratio"] > 0
    # a setting against another in one checkout: the sets recomputed in the backward, the same loss
    proc = subprocess.run(
        [sys.executable, profile, "time", str(batch), "--repeats", "1", "--baseline", str(ROOT), "--json", str(side)]
        + ["--overrides", "algo.checkpoint_counterfactual=true", "--baseline-overrides"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(side.read_text())
    assert result["baseline_overrides"] == [] and result["overrides"] == ["algo.checkpoint_counterfactual=true"]
    (row,) = result["rounds"]
    assert abs(row["baseline"]["loss"] - row["candidate"]["loss"]) < 1e-6


def test_algorithm_comparison_reads_runs_and_heldout_results(tmp_path):
    """Per run: first validation checkpoint below a rule, best checkpoint, held-out ratio to the best rule."""
    fields = "policy,demand,seed,mean_delay_s,throughput_vph,collisions,emergency_brakes"

    def results(path, policy_delays):
        lines = [fields] + [
            f"{p},{d},{s},{delay + s % 2},2000,0,0"
            for p, per_demand in policy_delays.items()
            for d, delay in per_demand.items()
            for s in (1000, 1001)
        ]
        path.write_text("\n".join(lines) + "\n")

    rules = tmp_path / "rules.csv"
    results(rules, {"lc2013": {"medium": 10.0, "high": 20.0}, "zipper": {"medium": 11.0, "high": 19.0}})
    args = []
    for algo, seed, delays in (("poca", 1, [40, 30, 28, 29]), ("mappo", 1, [40, 35, 33, 31])):
        run = tmp_path / f"{algo}_s{seed}"
        (run / "scalars").mkdir(parents=True)
        steps = [2048 * (i + 1) for i in range(4)]
        for name, values in (
            ("validation_mean_delay_s", delays),
            ("wall_s", [60, 120, 180, 240]),
            ("entropy", [0.3, 0.2, 0.2, 0.1]),
            ("explained_variance", [0.5] * 4),
            ("optimise_s", [9, 5, 5, 5]),
            ("collect_s", [9, 3, 3, 3]),
        ):
            (run / "scalars" / f"{name}.csv").write_text("".join(f"{s},{v}\n" for s, v in zip(steps, values)))
        heldout = tmp_path / f"{algo}.csv"
        results(heldout, {"trained_sampled": {"medium": 9.0 if algo == "poca" else 12.0, "high": 19.0}})
        args += ["--run", algo, str(seed), str(run), str(heldout)]
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "algorithm_comparison.py"),
            *args,
            "--rules",
            str(rules),
            "--validation-rules",
            "lc2013=30.9",
            "zipper=29.0",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (out / "comparison.md").read_text()
    poca, mappo = (
        next(line for line in table.splitlines() if line.startswith(f"| {a} | 1 |")) for a in ("poca", "mappo")
    )
    assert "| 4,096 (2 min) | 6,144 (3 min) | 28.0 (6,144) |" in poca  # first below 30.9 at 4,096, below 29 at 6,144
    assert "never | never | 31.0 (8,192) |" in mappo
    assert "5.00 / 3.00" in poca  # medians without the first (worker start) iteration
    assert "9.5 (0.90;" in poca and "12.5 (1.19;" in mappo  # medium: best rule lc2013 10.5
    assert "19.5 (1.00;" in poca  # high: best rule zipper 19.5
    assert (out / "validation_curves.png").stat().st_size > 0


def test_oracle_metering_never_triggered_is_zipper(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "oracle_metering.py"),
            "--seeds",
            "2000",
            "--demand",
            "high",
            "--zipper-m",
            "150",
            "--lanes",
            "both",
            "--trigger-mps",
            "0",
            "30",
            "--from-m",
            "150",
            "--window-m",
            "100",
            "--overrides",
            "env.episode_s=60",
            "--out",
            str(tmp_path),
            "--csv",
            str(tmp_path / "oracle.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads((tmp_path / "oracle_metering.json").read_text())
    with (tmp_path / "oracle.csv").open() as f:  # the episodes, one per setting here, as the evaluation writes them
        episodes = list(csv.DictReader(f))
    assert [(e["policy"], e["demand"], e["seed"]) for e in episodes] == [
        ("oracle_metering_0", "high", "2000"),
        ("oracle_metering_1", "high", "2000"),
    ]
    assert float(episodes[0]["mean_delay_s"]) == r["settings"][0]["levels"]["high"]["mean_delay_s"]
    assert set(r["rules"]) == {"lc2013", "zipper 150 m"} and len(r["settings"]) == 2
    never, always = (s["levels"]["high"] for s in r["settings"])  # a trigger of 0 m/s never fires, 30 always
    assert never == r["rules"]["zipper 150 m"]["high"]  # so it is the zipper rule, episode for episode
    assert always["mean_delay_s"] != never["mean_delay_s"]  # easing off upstream changes the traffic
    best = min(s["levels"]["high"]["mean_delay_s"] for s in r["settings"])
    best_rule = min(v["high"]["mean_delay_s"] for v in r["rules"].values())
    assert abs(r["best_ratio"]["high"] - best / best_rule) < 1e-12
    assert "| 150 | both | 0 | 150 | 100 | 0 | 0 |" in (tmp_path / "oracle_metering.md").read_text()


def test_headroom_cell_joins_rules_oracle_and_bound(tmp_path):
    headroom = script("benchmarks", "headroom")
    base = headroom.cell_overrides("lane_drop", "krauss", 0.6, 2500.0, [1.0])
    assert "+env.demand_levels_vph.x100=2500" in base and "+env.demand_levels_vph.x050=1250" in base
    assert not headroom.has_move_over(base)  # one continuing lane: nowhere to move over to
    assert headroom.has_move_over(headroom.cell_overrides("lane_drop_3", "krauss", 0.6, 4600.0, [1.0]))
    args = ["--roads", "lane_drop_3", "--drivers", "krauss", "--av-shares", "0.6", "--levels", "1.0"]
    args += ["--tuning-seeds", "2000", "--heldout-seeds", "1000", "1001", "--rules", "lc2013", "zipper"]
    args += [
        "--tag",
        "tiny",
        "--out",
        str(tmp_path),
        "--figure",
        str(tmp_path / "h.png"),
        "--overrides",
        "env.episode_s=30",
    ]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "headroom.py"), *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    cell = json.loads((tmp_path / "tiny" / "lane_drop_3__krauss__av0.6.json").read_text())
    assert cell["levels"]["x100"]["demand_vph"] == round(headroom.capacities("lane_drop_3", "krauss")["discharge_vph"])
    oracles = [t["params"] for t in cell["tried"]["oracle"]]
    assert {p["move_over_m"] for p in oracles if p["merging"] == "zipper"} == {0.0, 150.0}  # the courtesy is swept
    on_lc2013 = [p for p in oracles if p["merging"] == "lc2013"]  # metering on top of LC2013's lane changes
    assert on_lc2013 and all(p["zipper_m"] == p["move_over_m"] == 0 for p in on_lc2013)
    assert len(cell["tried"]["zipper"]) == len(headroom.RULE_GRIDS["coarse"]["zipper"]["zipper_m"])
    r = cell["heldout"]["x100"]
    delays = {p: v["mean_delay_s"] for p, v in r["policies"].items()}
    assert set(delays) == {"lc2013", "zipper", "oracle"} and all(v["n"] == 2 for v in r["policies"].values())
    assert r["best_rule"] == min(("lc2013", "zipper"), key=delays.get)  # chosen on the held-out seeds
    assert abs(r["headroom"] - (1 - delays["oracle"] / delays[r["best_rule"]])) < 1e-9
    episodes = [e for e in cell["heldout_episodes"] if e["policy"] == "oracle"]
    assert sorted(e["seed"] for e in episodes) == [1000, 1001]
    assert abs(sum(e["mean_delay_s"] for e in episodes) / 2 - delays["oracle"]) < 1e-9
    assert 0 <= r["queue_at_max_flow_s"] <= r["queue_at_discharge_s"]  # a faster server never queues longer
    assert r["bound_s"] == r["queue_at_max_flow_s"] + r["free_flow_delay_s"] and r["free_flow_delay_s"] > 0
    table = (tmp_path / "headroom_tiny.md").read_text()
    assert "| lane_drop_3 | krauss | 0.6 | 4,621 (1.0) |" in table and "Held-out seeds 1000-1001" in table
    assert (tmp_path / "h.png").stat().st_size > 0
    again = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "headroom.py"), *args], capture_output=True, text=True, cwd=ROOT
    )
    assert again.returncode == 0 and "done already" in again.stdout  # a written cell is not recomputed
    reuse = [*args[: args.index("--tag")], "--tag", "reused", "--tuned-from", "tiny", "--out", str(tmp_path)]
    reuse += ["--overrides", "env.episode_s=30"]
    again = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "headroom.py"), *reuse], capture_output=True, text=True, cwd=ROOT
    )
    assert again.returncode == 0, again.stderr[-3000:]
    reused = json.loads((tmp_path / "reused" / "lane_drop_3__krauss__av0.6.json").read_text())
    assert reused["tuned_from"] == "tiny" and reused["tried"] == cell["tried"]  # no tuning of its own
    assert reused["heldout"] == cell["heldout"]  # the same settings on the same seeds: the same episodes


def test_bottleneck_inflow_outflow_counts_the_exit_flow(tmp_path):
    out = tmp_path / "inflow_outflow.json"
    cmd = [sys.executable, str(ROOT / "experiments" / "bottleneck_inflow_outflow.py"), "--drivers", "krauss", "eidm"]
    cmd += ["--inflows", "1200", "--seeds", "1", "--end-s", "120", "--from-s", "60", "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = json.loads(out.read_text())["runs"]
    assert [r["drivers"] for r in runs] == ["krauss", "eidm"]
    assert all(600 < r["outflow_vph"] < 1800 and r["backlog"] == 0 for r in runs), runs


def test_fair_comparison_report_pairs_each_algorithm_with_lc2013_and_poca(tmp_path, monkeypatch):
    """The report from cached held-out rows (no training): per held-out seed the algorithm's mean over
    its training seeds, paired against lc2013 and against POCA; rliable's statistics across runs."""
    import argparse

    fc = script("experiments", "fair_comparison")
    seeds, out = [1000, 1001, 1002], tmp_path / "out"

    def rows(policy, base):
        return [
            {"policy": policy, "demand": d, "seed": str(s), "mean_delay_s": str(base + i + (5 if d == "high" else 0))}
            for d in fc.DEMANDS
            for i, s in enumerate(seeds)
        ]

    runs = {}
    for name, base in (("poca_recipe", 10.0), ("mappo_recipe", 12.0)):
        for seed in (3, 4):
            key = f"{name}_s{seed}"
            fc.atomic_json(
                out / "final" / f"{key}.json",
                {"seed": seed, "frames": 4096, "train_wall_s": 600.0, "run_dir": str(tmp_path / key)},
            )
            delay = base + (seed - 3)  # seed 4 one second slower
            runs[key] = {
                "samples": rows("trained_sampled", delay),
                "wall_clock": rows("trained_sampled", delay),
                "wall_clock_frames": 2048,
                "wall_clock_checkpoint": str(tmp_path / key / "equal_time"),
            }
    fc.atomic_json(out / "heldout.json", {"runs": runs, "rules": rows("lc2013", 10.0)})
    monkeypatch.setattr(fc, "checkpoint_at", lambda run, wall_s: run / "equal_time")  # the cached rows' checkpoint
    a = argparse.Namespace(out=out, runs=tmp_path / "runs", heldout_seeds=seeds, eval_extra=[], reps=100, tune_dir=None)
    text = fc.report(a)
    samples = text.split("### equal wall-clock")[0].split("| algorithm | IQM")[0]
    lines = {line.split(" | ")[0].strip("| "): line for line in samples.splitlines()}
    # POCA: mean of 10 and 11 = 10.5 per seed offset -> +0.5 s over lc2013 on every seed; MAPPO +2.5, +2.0 over POCA
    assert "| +0.5 (+0.5, +0.5) |" in lines["poca_recipe"]
    assert "| +2.5 (+2.5, +2.5) | +2.0 (+2.0, +2.0) |" in lines["mappo_recipe"]
    assert "| 4,096 | 10 |" in lines["mappo_recipe"]
    assert "| mappo_recipe | " in text and "0.00 (0.00, 0.00) |" in text  # MAPPO never beats POCA
    assert "| 2,048 |" in text.split("### equal wall-clock")[1]


def test_scale_agents_times_collection_critic_and_update_per_active_agent_step(tmp_path):
    out, png = tmp_path / "scale.json", tmp_path / "scale.png"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "scale_agents.py"), "--no-default", "--slots", "8"]
    cmd += ["--frames", "16", "--warmup", "2", "--minibatches", "1", "--repeats", "1", "--json", str(out)]
    cmd += ["--plot", str(png), "--overrides", "collector.workers=1", "algo.minibatch_size=8"]
    cmd += ["model.hidden=16", "model.heads=2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    row = json.loads(out.read_text())["variants"]["slots_8"]
    # the motorway at peak demand with a share of AVs that grows with the slots
    assert "env.max_agents=8" in row["overrides"] and "env.av_share=0.03125" in row["overrides"]
    c, u = row["collect"], row["update"]
    assert c["slots"] == 8 and c["frames"] == 16 and 0 < c["active_agents"] <= 8
    assert c["env_step_s"] > 0 and c["actor_forward_s"] > 0
    assert u["critic_s"] > 0 and u["value_s"] > 0 and u["counterfactual_s"] == u["critic_s"] - u["value_s"]
    # 3 epochs x 2 minibatches of 8 steps, one of them timed, the rest extrapolated
    assert u["minibatches"] == 6 and u["timed_minibatches"] == 1 and u["update_extrapolated"]
    assert abs(u["update_s"] - (u["targets_s"] + u["buffer_s"] + 6 * u["minibatch_s"])) < 1e-9
    assert u["fits"] and u["rss_peak_bytes"] >= u["rss_setup_bytes"] > 0
    assert abs(row["update_s_per_agent_step"] - u["update_s"] / (16 * c["active_agents"])) < 1e-12
    assert png.stat().st_size > 0


def test_critic_saved_bytes_splits_per_step_pair_and_deciding_pair():
    cmd = [sys.executable, str(ROOT / "benchmarks" / "critic_saved_bytes.py"), "--slots", "8", "--deciding", "2"]
    cmd += ["--steps", "2", "--hidden", "16", "--heads", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    # more deciding agents keep more for the backward; the value alone keeps the least
    assert 0 < out["value_bytes_per_step"] < out["sets_k1_bytes_per_step"] < out["sets_bytes_per_step"]
    assert out["sets_bytes_per_step"] < out["sets_2k_bytes_per_step"]
    assert out["bytes_per_deciding_pair"] > 0
    assert abs(out["deciding_pairs_bytes_per_step"] - out["bytes_per_deciding_pair"] * 2 * 7) < 1e-6


def test_fair_comparison_keeps_the_recipe_unless_a_setting_is_better_by_a_paired_interval(tmp_path):
    import argparse

    fc = script("experiments", "fair_comparison")
    out = tmp_path / "out"
    base = [20.0, 31.0, 25.0, 40.0]

    def write(algo, setting, delays):
        sel = {d: {str(920 + i): v + (5 if d == "high" else 0) for i, v in enumerate(delays)} for d in fc.DEMANDS}
        mean = sum(v for per in sel.values() for v in per.values()) / 8
        fc.atomic_json(out / "tune" / f"{algo}_{setting}_s0.json", {"selection": sel, "selection_mean_delay_s": mean})

    for algo in fc.ALGOS:
        write(algo, "recipe", base)
    write("poca", "value_norm", [v - 0.5 for v in base])  # better on every episode by 0.5 s: chosen
    write("mappo", "value_norm", [base[0] - 6, base[1] + 4, base[2] - 6, base[3] + 4])  # lower mean, noise
    write("ippo", "value_norm", [v + 1 for v in base])
    a = argparse.Namespace(out=out, settings=["recipe", "value_norm"], tune_dir=None)
    assert fc.tuned(a) == {"poca": "value_norm", "mappo": "recipe", "ippo": "recipe"}
    # --tune-dir: another comparison's final runs take their settings from this one's tuning
    other = argparse.Namespace(out=tmp_path / "other", settings=["recipe", "value_norm"], tune_dir=out)
    assert fc.tuned(other) == fc.tuned(a)
    assert fc.tuned(argparse.Namespace(out=tmp_path / "other", settings=["recipe"], tune_dir=None)) == {}


def test_fair_comparison_rescores_the_equal_wall_clock_checkpoint_when_a_shorter_run_of_the_seed_lands(
    tmp_path, monkeypatch
):
    import argparse
    import shutil

    fc = script("experiments", "fair_comparison")
    out = tmp_path / "out"
    row = [{"policy": "lc2013", "demand": "high", "seed": "1000", "mean_delay_s": "10"}]
    fc.atomic_json(out / "final" / "poca_x_s3.json", {"seed": 3, "train_wall_s": 600.0, "run_dir": str(tmp_path / "p")})
    cached = {
        "samples": row,
        "wall_clock": row,
        "wall_clock_frames": 9,
        "wall_clock_checkpoint": str(tmp_path / "p" / "600"),
    }
    fc.atomic_json(out / "heldout.json", {"runs": {"poca_x_s3": cached}, "rules": row})
    scored = []
    monkeypatch.setattr(fc, "score", lambda ckpt, *args, **kw: scored.append(str(ckpt)) or row)
    monkeypatch.setattr(fc, "checkpoint_at", lambda run, wall_s: run / f"{wall_s:.0f}")
    for name in ("p", "m"):
        (tmp_path / name / "checkpoints").mkdir(parents=True)
    from torchrl.checkpoint import Checkpoint  # what merge_rl.analysis.runs reads a checkpoint's steps from

    monkeypatch.setattr(Checkpoint, "manifest", lambda p: {"metadata": {"counters": {"frames": 1}}})
    a = argparse.Namespace(out=out, runs=tmp_path / "runs", heldout_seeds=[1000], eval_extra=[])
    fc.heldout(a)
    assert scored == []  # alone, its own time: the cached rows stand
    fc.atomic_json(
        out / "final" / "mappo_x_s3.json", {"seed": 3, "train_wall_s": 300.0, "run_dir": str(tmp_path / "m")}
    )
    fc.heldout(a)
    # MAPPO's samples and equal-time rows, and POCA's checkpoint at MAPPO's 300 s
    assert sorted(scored) == sorted([str(tmp_path / "m"), str(tmp_path / "m" / "300"), str(tmp_path / "p" / "300")])
    # the run folders gone (a fresh machine): the cached rows stand, nothing is scored
    shutil.rmtree(tmp_path / "p"), shutil.rmtree(tmp_path / "m")
    scored.clear()
    assert fc.heldout(a)["runs"]["mappo_x_s3"]["wall_clock_checkpoint"] == str(tmp_path / "m" / "300") and not scored


def test_fair_comparison_report_states_each_algorithms_tuning_budget(tmp_path):
    import argparse

    fc = script("experiments", "fair_comparison")
    out = tmp_path / "out"
    for algo in fc.ALGOS:
        for setting, wall in (("recipe", 600.0), ("value_norm", 300.0)):
            sel = {d: {"920": 20.0 if setting == "recipe" else 10.0, "921": 21.0} for d in fc.DEMANDS}
            data = {"selection": sel, "selection_mean_delay_s": 18.0, "frames": 102400, "train_wall_s": wall}
            fc.atomic_json(out / "tune" / f"{algo}_{setting}_s0.json", data)
    a = argparse.Namespace(out=out, settings=["recipe", "value_norm"], tune_dir=None)
    rows = {line.split(" | ")[0].strip("| "): line for line in fc.tuning_budget(a)}
    # two settings each, 2 x 102,400 steps, 15 minutes; value_norm not better by a paired interval (n = 4)
    assert rows["mappo"] == "| mappo | 2 | 204,800 | 15 | recipe |"


def test_fair_comparison_time_to_quality_is_the_first_candidate_at_lc2013s_level(tmp_path, monkeypatch):
    """Checkpoints within the margin of the run's best validation delay are scored in training order;
    the first whose paired interval against lc2013 reaches zero is the time to quality."""
    import argparse

    from torch import nn
    from torchrl.checkpoint import Checkpoint, CheckpointRotation

    fc = script("experiments", "fair_comparison")
    out, run = tmp_path / "out", tmp_path / "run"
    seeds = [1000, 1001, 1002]
    rotation = CheckpointRotation(run / "checkpoints", keep_last=10)
    validation = {1000: 40.0, 2000: 30.0, 3000: 29.0, 4000: 28.0}  # 1000 is no candidate (> 28 x 1.15)
    for frames in validation:
        rotation.save(Checkpoint(model=nn.Linear(1, 1)), step=frames, metadata={"counters": {"frames": frames}})
    (run / "scalars").mkdir()
    (run / "scalars" / "validation_mean_delay_s.csv").write_text("".join(f"{f},{v}\n" for f, v in validation.items()))
    (run / "scalars" / "wall_s.csv").write_text("".join(f"{f},{f * 0.06}\n" for f in validation))
    fc.atomic_json(out / "final" / "poca_lr_1e-3_s3.json", {"seed": 3, "run_dir": str(run)})

    def rows(policy, delays):
        return [
            {"policy": policy, "demand": d, "seed": str(s), "mean_delay_s": str(v + (5 if d == "high" else 0))}
            for d in fc.DEMANDS
            for s, v in zip(seeds, delays)
        ]

    fc.atomic_json(out / "heldout.json", {"runs": {}, "rules": rows("lc2013", [10.0, 12.0, 11.0])})
    held = {2000: [11.0, 13.5, 12.0], 3000: [9.5, 12.5, 11.0], 4000: [9.0, 11.0, 10.0]}  # 3000: -0.5..+0.5
    scored = []

    def fake_score(ckpt, *args, **kwargs):
        frames = Checkpoint.manifest(ckpt)["metadata"]["counters"]["frames"]
        scored.append(frames)
        return rows("trained_sampled", held[frames])

    monkeypatch.setattr(fc, "score", fake_score)
    a = argparse.Namespace(
        out=out, runs=tmp_path / "runs", heldout_seeds=seeds, eval_extra=[], ttq_max=6, only=["mappo"]
    )
    assert "poca" not in fc.time_to_quality(a) and scored == []  # --only mappo: POCA's run is not timed
    a.only = None
    text = fc.time_to_quality(a)
    assert scored == [2000, 3000]  # in order, stopping at the first at the level
    assert "| poca_lr_1e-3_s3 | 3,000 | 3.0 | +0.0 (" in text and "| 2 / 3 |" in text
    assert fc.time_to_quality(a) == text and scored == [2000, 3000]  # cached: nothing scored again


def test_fair_comparison_ships_each_algorithms_final_run_best_on_the_selection_seeds(tmp_path, monkeypatch):
    import argparse
    import shutil

    fc = script("experiments", "fair_comparison")
    out = tmp_path / "out"
    delays = {"poca_lr_1e-3_s3": 14.0, "poca_lr_1e-3_s4": 12.0, "poca_group_value_lr_1e-3_s3": 1.0}
    for key in delays:  # each run a copy of a shipped checkpoint
        shutil.copytree(ROOT / "pretrained" / "cooperative", tmp_path / key)
        fc.atomic_json(out / "final" / f"{key}.json", {"run_dir": str(tmp_path / key)})

    def fake_score(ckpt, seeds, demands, *args, **kwargs):
        return [{"demand": d, "seed": s, "mean_delay_s": delays[Path(ckpt).name]} for d in demands for s in seeds]

    monkeypatch.setattr(fc, "score", fake_score)
    a = argparse.Namespace(out=out, pretrained=tmp_path / "pretrained", selection_seeds=[920], eval_extra=[])
    text = fc.ship(a)
    # the ablation is not shipped; the lower selection delay is; MAPPO and IPPO have no final run here
    assert "| pretrained/cooperative | poca | poca_lr_1e-3_s4 |" in text and "cooperative_mappo" not in text
    assert sorted(p.name for p in (tmp_path / "pretrained").iterdir()) == ["cooperative"]
    assert fc.ship(a) == text  # scored once, cached
    # the shipped run's folder gone (run folders do not outlive the machine): it stays shipped, nothing exported again
    shutil.rmtree(tmp_path / "poca_lr_1e-3_s4")
    assert fc.ship(a) == text and (tmp_path / "pretrained" / "cooperative" / "manifest.json").is_file()


def test_fair_comparison_behaviour_row_reads_merge_requests_by_band_and_ease_off_by_lane():
    import torch

    fc = script("experiments", "fair_comparison")
    data = {
        "ending": torch.tensor([True, True, True, True, False, False]),
        "distance": torch.tensor([10.0, 60.0, 140.0, 250.0, 30.0, 280.0]),
        "p_merge": torch.tensor([0.9, 0.4, 0.2, 0.1, 0.0, 0.0]),
        "p_ease": torch.tensor([0.0, 0.2, 0.4, 0.6, 0.1, 0.3]),
    }
    row = fc.behaviour_row(data)
    assert row["p_merge_0_50"] == pytest.approx(0.9)
    assert row["p_merge_50_150"] == pytest.approx(0.3)  # 60 m and 140 m
    assert row["p_merge_150_inf"] == pytest.approx(0.1)
    assert row["p_ease_ending"] == pytest.approx(0.3) and row["p_ease_continuing"] == pytest.approx(0.2)
    assert row["decisions"] == 6

    # a band where no AV of the run was left reads "none there", not nan
    far = {k: v[2:] for k, v in data.items()}  # the ending lane's AVs at 140 m and beyond only
    table = fc.behaviour_table({"run_s0": fc.behaviour_row(far)})
    assert "| run_s0 | none there | 0.200 | 0.100 | 0.500 | 0.200 |" in table and "nan" not in table
