"""Evaluation on real SUMO: well-formed outputs, repeatable rows, metrics that agree with SUMO's own files."""

from __future__ import annotations

import csv
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from merge_rl.config import ConfigError
from merge_rl.evaluation.evaluate import ROW_KEYS, evaluate

RULES = ["lc2013", "always_merge", "gap_acceptance", "keep_lane", "random"]
SHORT = ["env.episode_s=60", "demand=[high]"]
HEADLINE = [
    "policy",
    "demand",
    "seed",
    "merge_success_rate",
    "collisions_per_1000_veh",
    "emergency_brakes_per_1000_veh",
    "mean_speed_mps",
    "throughput_vph",
    "mean_travel_time_s",
]


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _key(row):
    return row["policy"], row["demand"], row["seed"], row["episode"]


@pytest.fixture(scope="module")
def rules_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rules")
    rows = evaluate(
        [f"policies=[{','.join(RULES)}]", "seeds=[1,2]", *SHORT, f"out_dir={out}", f"timespace_compare={RULES[-1]}"]
    )
    return out, rows


def test_rule_policies_write_well_formed_files(rules_run):
    out, rows = rules_run
    assert len(rows) == len(RULES) * 2
    table = _read_csv(out / "results.csv")
    assert list(table[0]) == list(ROW_KEYS) and set(HEADLINE) <= set(table[0])
    assert [(r["policy"], int(r["seed"])) for r in table] == [(p, s) for p in RULES for s in (1, 2)]
    for r in table:
        assert 0.0 <= float(r["merge_success_rate"]) <= 1.0
        assert float(r["vehicles_departed"]) > 10 and float(r["mean_speed_mps"]) > 0
    summary = _read_csv(out / "summary.csv")
    assert [s["policy"] for s in summary] == RULES and all(s["n"] == "2" for s in summary)
    assert {"mean_travel_time_s_mean", "mean_travel_time_s_ci95"} <= set(summary[0])
    md = (out / "summary.md").read_text()
    assert md.startswith("| policy | demand | n |") and all(f"| {p} | high | 2 |" in md for p in RULES)
    for metric in HEADLINE[3:]:
        assert (out / f"compare_{metric}.png").stat().st_size > 5000
    assert (out / "timespace.png").stat().st_size > 5000
    traj = _read_csv(out / "timespace.csv")
    assert {"time", "vehicle", "x", "speed", "av"} <= set(traj[0]) and len({t["vehicle"] for t in traj}) > 10
    assert any(t["av"] == "True" for t in traj) and any(t["av"] == "False" for t in traj)
    # the second diagram: another policy on the same demand and seed (the same traffic)
    assert (out / f"timespace_{RULES[-1]}.png").stat().st_size > 5000
    other = _read_csv(out / f"timespace_{RULES[-1]}.csv")
    assert {t["vehicle"] for t in other} & {t["vehicle"] for t in traj}


def test_same_seed_twice_gives_identical_rows(rules_run, tmp_path):
    out, rows = rules_run
    again = evaluate([f"policies=[{','.join(RULES)}]", "seeds=[2]", *SHORT, f"out_dir={tmp_path}"])
    assert again == [r for r in rows if r["seed"] == 2]
    # and different seeds give different episodes
    first = {r["policy"]: r for r in rows if r["seed"] == 1}
    assert any(first[r["policy"]]["vehicles_departed"] != r["vehicles_departed"] for r in again)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A real (one-iteration) training run of the smoke preset."""
    run = tmp_path_factory.mktemp("train")
    cmd = [
        sys.executable,
        "-m",
        "merge_rl.train",
        "experiment=smoke",
        "collector.workers=1",
        "env.episode_s=60",
        "collector.frames_per_batch=60",
        "collector.total_frames=60",
        "algo.minibatch_size=60",
        f"run_dir={run}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return run


def test_trained_policy_is_scored_like_the_rules_serially_and_in_workers(checkpoint, rules_run, tmp_path):
    _, rule_rows = rules_run
    serial = evaluate(
        ["policies=[trained]", f"checkpoint={checkpoint}", "seeds=[1,2]", *SHORT, f"out_dir={tmp_path / 'a'}"]
    )
    assert [(r["policy"], r["seed"]) for r in serial] == [("trained", 1), ("trained", 2)]
    assert all(0.0 <= r["merge_success_rate"] <= 1.0 and r["vehicles_departed"] > 10 for r in serial)
    parallel = evaluate(
        [
            "policies=[trained,random]",
            f"checkpoint={checkpoint}",
            "seeds=[2]",
            "workers=2",
            *SHORT,
            f"out_dir={tmp_path / 'b'}",
        ]
    )
    assert parallel[0] == serial[1]  # same job, other process: same row
    assert parallel[1] == next(r for r in rule_rows if r["policy"] == "random" and r["seed"] == 2)
    assert (tmp_path / "b" / "timespace.png").stat().st_size > 5000  # of `trained`, the first policy


def test_trained_sampled_is_seeded_by_the_job_and_parallel_safe(checkpoint, tmp_path):
    args = ["policies=[trained_sampled]", f"checkpoint={checkpoint}", "seeds=[1,2]", *SHORT]
    serial = evaluate([*args, f"out_dir={tmp_path / 'a'}"])
    parallel = evaluate([*args, "workers=2", f"out_dir={tmp_path / 'b'}"])
    assert [(r["policy"], r["seed"]) for r in serial] == [("trained_sampled", 1), ("trained_sampled", 2)]
    assert serial == parallel  # the draws come from the job's seed, not from the process


def test_trained_sampled_is_a_default_policy_only_for_the_cooperative_action_set():
    from merge_rl.config import EnvConfig, default_policies

    assert "trained_sampled" not in default_policies(EnvConfig())
    assert "trained_sampled" in default_policies(EnvConfig(actions="cooperative"))


def test_missing_checkpoint_is_a_one_line_error_naming_checkpoint(tmp_path):
    with pytest.raises(ConfigError) as info:
        evaluate(["policies=[trained,lc2013]", f"checkpoint={tmp_path / 'nothing'}", f"out_dir={tmp_path}"])
    assert str(info.value).startswith("checkpoint") and "\n" not in str(info.value)


# random merge requests with every vehicle an AV and a low threshold give SUMO-reported emergency
# brakes; keep-lane with a short teleport time gives teleports. Collisions stay 0 under SUMO's safe
# lane changes: for them the check is 0 == 0 against the collision list and the statistics.
AGREEMENT_CASES = {
    "emergency_brakes": ["policies=[random]", "env.av_share=1.0", "env.max_agents=64", "env.emergency_decel_mps2=0.5"],
    "teleports": ["policies=[keep_lane]", "env.av_share=0.5", "env.time_to_teleport_s=10"],
}


@pytest.mark.parametrize("case", list(AGREEMENT_CASES))
def test_metrics_agree_with_sumo_outputs(case, tmp_path):
    trip, stat, coll = tmp_path / "trips.xml", tmp_path / "stats.xml", tmp_path / "collisions.xml"
    extra = f"env.sumo_extra_args=[--tripinfo-output,{trip},--statistic-output,{stat},--collision-output,{coll}]"
    (row,) = evaluate(
        [
            *AGREEMENT_CASES[case],
            "seeds=[3]",
            "demand=[high]",
            "env.episode_s=120",
            extra,
            f"out_dir={tmp_path / 'out'}",
        ]
    )
    trips = ET.parse(trip).getroot().findall("tripinfo")
    stats = ET.parse(stat).getroot()
    assert row["vehicles_arrived"] == len(trips) > 20
    assert row["mean_travel_time_s"] == pytest.approx(
        sum(float(t.get("duration")) for t in trips) / len(trips), rel=1e-6
    )
    assert row["throughput_vph"] == pytest.approx(len(trips) * 3600 / 120)
    assert row["vehicles_departed"] == int(stats.find("vehicles").get("inserted"))
    safety = stats.find("safety")
    assert row["collisions"] == int(safety.get("collisions")) == len(ET.parse(coll).getroot().findall("collision"))
    assert row["emergency_brakes"] == int(safety.get("emergencyBraking"))
    assert row["teleports"] == int(stats.find("teleports").get("total"))
    assert row[case] > 0  # the case's count is not a trivial 0 == 0


def test_default_policies_without_a_shipped_policy_are_the_rules_with_a_note(monkeypatch, tmp_path, capsys):
    import merge_rl.config as config
    from merge_rl.evaluation.evaluate import compose_eval

    monkeypatch.setitem(config.PRETRAINED, "cooperative", tmp_path / "not_shipped")
    cfg = compose_eval(["scenario=cooperative"])
    assert cfg.policies == [p for p in config.policy_names() if p not in config.TRAINED_POLICIES]
    assert "scoring the rules only" in capsys.readouterr().err
    # named explicitly, a missing checkpoint stays an error
    with pytest.raises(ConfigError, match="does not exist"):
        evaluate(["scenario=cooperative", "policies=[trained,lc2013]", f"out_dir={tmp_path}"])


def test_the_trained_policy_meets_the_evaluations_traffic_and_keeps_its_own_observation():
    # `evaluate env.av_share=0.3` once ran the trained policy at its checkpoint's share (0.6) next
    # to rules at 0.3: the same table, different traffic. The share is traffic, like the demand.
    from merge_rl.composition import compose
    from merge_rl.evaluation.evaluate import policy_env

    trained = compose(["scenario=cooperative"]).env  # what a checkpoint holds
    asked = compose(
        [
            "scenario=cooperative",
            "env.av_share=0.3",
            "env.max_agents=64",
            "env.neighbour_range_m=50",
            "env.episode_s=120",
        ]
    ).env
    env = policy_env("trained_sampled", "medium", asked, trained)
    assert (env.av_share, env.demand, env.episode_s) == (0.3, "medium", 120.0)  # the evaluation's traffic and horizon
    assert env.neighbour_range_m == trained.neighbour_range_m  # its own observation
    assert env.max_agents == 64 > trained.max_agents  # a slot for every AV the evaluation's env has slots for
    rule = policy_env("zipper", "medium", asked, trained)
    assert (rule.av_share, rule.demand, rule.max_agents) == (0.3, "medium", 64)
