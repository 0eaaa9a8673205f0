"""Score policies on the same held-out seeds and demand levels, through the same env and metrics.

    python -m merge_rl.evaluate                                   # all policies, seeds 1000..1009, low/medium/high
    python -m merge_rl.evaluate policies=[lc2013,always_merge,gap_acceptance] demand=[high] seeds=[1,2,3]
    python -m merge_rl.evaluate checkpoint=runs/2026-01-01_12-00-00 policies=[trained,lc2013] workers=2
    python -m merge_rl.evaluate env.episode_s=600 out_dir=eval/long timespace_policy=lc2013

One job per (policy, demand, seed): a fresh :class:`~merge_rl.envs.MergeEnv` for that demand,
``env.set_seed(seed)``, then ``episodes`` consecutive rollouts until the horizon, each summarised
by :func:`~merge_rl.evaluation.summary.episode_summary`. A job depends only on its (policy, demand, seed)
and the config, so the same job twice gives identical rows, in one process or in ``workers``
processes (``ProcessPoolExecutor``, spawn: one libsumo per process).

Policies: the registered rules of :mod:`merge_rl.policies` (``lc2013`` runs with its
``env_overrides``, i.e. ``env.control=lc2013``; ``random`` draws from a generator seeded by
the job's seed), ``trained``, the greedy actor of ``checkpoint`` (:func:`merge_rl.load_policy`), and
``trained_sampled``, the same actor sampling (torch seeded by the job's seed).
The trained policy runs in the env its checkpoint was trained with (road, step lengths,
observation, slots, control, reward), except for the fields in :data:`EVAL_ENV_FIELDS`, taken from
this config so that every policy meets the same traffic (demand, AV share), horizon and metric
definitions; other differences from ``env`` are printed as notes.

Writes to ``out_dir``: ``results.csv`` / ``results.json`` (one row per policy, demand, seed and
episode), ``summary.csv`` / ``summary.md`` (mean and 95% t-interval per policy and demand),
``compare_<metric>.png`` per headline metric, and ``timespace.png`` / ``timespace.csv`` (one
episode of ``timespace_policy`` at ``timespace_demand``, ``timespace_seed``), with
``timespace_<policy>.png`` / ``.csv`` of ``timespace_compare`` on the same demand and seed.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

import matplotlib.pyplot as plt
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf
from tqdm.auto import tqdm

from merge_rl.composition import compose
from merge_rl.config import (
    TRAINED_POLICIES,
    CheckpointChoice,
    ConfigError,
    EnvConfig,
    EvalConfig,
    RuleConfig,
    default_checkpoint,
)
from merge_rl.envs import MergeEnv
from merge_rl.evaluation.plotting import comparison_chart, time_space_diagram
from merge_rl.evaluation.summary import HEADLINE_KEYS, SUMMARY_KEYS, aggregate, episode_summary
from merge_rl.policies import make_rule_policy, rule
from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint
from merge_rl.training.policy import load_policy

# env fields the trained policy takes from the evaluation config rather than from its checkpoint:
# the road and the traffic (demand and the AV share: every policy meets the same vehicles; each AV acts on its
# own observation, so a policy trained at one share runs at any), the horizon, the metric
# definitions and the tooling (SUMO backend and extra args); the road's speed limit (the traffic's
# speeds) and no distribution of roads (env.mix: the evaluation's road is the one driven)
EVAL_ENV_FIELDS = (
    "road",
    "mix",
    "speed_limit_mps",
    "demand",
    "demand_levels_vph",
    "av_share",
    "episode_s",
    "merge_hold_share",
    "emergency_decel_mps2",
    "stuck_speed_mps",
    "stuck_distance_m",
    "backend",
    "sumo_extra_args",
)
ROW_KEYS = ("policy", "demand", "seed", "episode", "episode_seed", *SUMMARY_KEYS)


# -- configuration --------------------------------------------------------------------------
def compose_eval(overrides: Sequence[str] | None = None) -> EvalConfig:
    """Compose ``conf/evaluate.yaml`` with command-line style overrides, outside a Hydra app."""
    return compose(overrides, config_name="evaluate")


def checkpoint_path(cfg: EvalConfig) -> Path:
    """The checkpoint of ``trained`` (``checkpoint``, default the shipped policy of the action set:
    ``<repo>/pretrained/poca`` or ``pretrained/cooperative``), resolved."""
    path = Path(cfg.checkpoint) if cfg.checkpoint else default_checkpoint(cfg.env)
    if not path.exists():
        what = "the pretrained policy" if not cfg.checkpoint else "checkpoint"
        raise ConfigError(
            f"checkpoint: {what} {str(path)!r} does not exist; pass checkpoint=PATH (a checkpoint "
            "or run folder) or leave `trained` out of policies"
        )
    return resolve_checkpoint(path, CheckpointChoice(cfg.which).value)


def checkpoint_env(path: Path) -> EnvConfig:
    """The env config stored in checkpoint ``path`` (written by :func:`merge_rl.training.loop.train`)."""
    return checkpoint_config(path).env


def policy_env(policy: str, demand: str, env: EnvConfig, trained_env: EnvConfig | None = None) -> EnvConfig:
    """The env config a policy is scored in at ``demand`` (see the module docstring)."""
    if policy in TRAINED_POLICIES:
        base = dataclasses.replace(trained_env, **{f: getattr(env, f) for f in EVAL_ENV_FIELDS})
        # it acts for every AV present: slots for as many as the evaluation's env has, at least its own
        base.max_agents = max(trained_env.max_agents, env.max_agents)
    else:
        base = env
    base = dataclasses.replace(base, demand=demand)
    overrides = [] if policy in TRAINED_POLICIES else rule(policy).env_overrides
    if overrides:
        node = OmegaConf.structured(base)
        for item in overrides:
            key, value = item.split("=", 1)
            OmegaConf.update(node, key.removeprefix("env."), value)
        base = OmegaConf.to_object(node)
    base.validate()
    return base


def _env_notes(env: EnvConfig, trained_env: EnvConfig) -> list[str]:
    ours = dataclasses.asdict(policy_env("trained", env.demand, env, trained_env))
    theirs = dataclasses.asdict(env)
    return [
        f"note: trained runs with its checkpoint's env.{k}={ours[k]!r} (evaluation env: {theirs[k]!r})"
        for k in ours
        if k not in EVAL_ENV_FIELDS and ours[k] != theirs[k] and k != "control"
    ]


# -- one job --------------------------------------------------------------------------------
class TrajectoryRecorder:
    """``env.rollout`` callback: every vehicle's position and speed after each decision step.

    Reads the env's own latest read of the road (``env.episode.road``), so it adds no SUMO
    queries. Columns: ``time`` [s], ``vehicle``, ``x`` (the route coordinate ``s`` [m]),
    ``speed`` [m/s], ``lane`` (the lateral lane, 0 = the rightmost), ``av``.
    """

    def __init__(self) -> None:
        self.columns: dict[str, list] = {k: [] for k in ("time", "vehicle", "x", "speed", "lane", "av")}

    def __call__(self, env, tensordict=None) -> None:
        road = env.episode.road
        if road is None:
            return
        now = env.session.time
        c = self.columns
        c["time"] += [now] * len(road.ids)
        c["vehicle"] += list(road.ids)
        c["x"] += road.x.tolist()
        c["speed"] += road.speed.tolist()
        c["lane"] += road.lane.tolist()
        c["av"] += road.av.tolist()


@dataclasses.dataclass(frozen=True)
class Job:
    policy: str
    demand: str
    seed: int
    episodes: int
    env: EnvConfig
    checkpoint: str | None = None  # resolved checkpoint file, for `trained`
    record: bool = False  # record the first episode's trajectory
    rules: RuleConfig = dataclasses.field(default_factory=RuleConfig)  # parameters of the rule policies


def make_policy(
    name: str, seed: int, checkpoint: str | None = None, env: EnvConfig | None = None, rules: RuleConfig | None = None
):
    """The TensorDict module of policy ``name``; ``random`` is seeded by ``seed``; the rules read
    ``env``'s normalised observation with the parameters ``rules``."""
    if name in TRAINED_POLICIES:
        return load_policy(checkpoint, greedy=name == "trained")
    return make_rule_policy(name, rules or RuleConfig(), env=env or EnvConfig(), seed=seed)


def run_job(job: Job) -> tuple[list[dict], dict | None]:
    """Rows of one (policy, demand, seed) job and, if ``job.record``, its first episode's trajectory."""
    policy = make_policy(job.policy, job.seed, job.checkpoint, job.env, job.rules)
    env = MergeEnv(job.env)
    rows, trajectory = [], None
    try:
        env.set_seed(job.seed)
        torch.manual_seed(job.seed)  # trained_sampled's draws: a job's rows depend on its seed alone
        for episode in range(job.episodes):
            recorder = TrajectoryRecorder() if job.record and episode == 0 else None
            with torch.no_grad():
                r = env.rollout(10**7, policy, break_when_any_done=True, callback=recorder)
            summary = episode_summary(r["next", "metrics"], job.env.episode_s)
            rows.append(
                {
                    "policy": job.policy,
                    "demand": job.demand,
                    "seed": job.seed,
                    "episode": episode,
                    "episode_seed": env.episode_seed,
                    **summary,
                }
            )
            if recorder is not None:
                trajectory = recorder.columns
    finally:
        env.close()
    return rows, trajectory


def _run_job_in_worker(job: Job) -> tuple[list[dict], dict | None]:
    torch.set_num_threads(1)
    return run_job(job)


# -- the evaluation -------------------------------------------------------------------------
def make_jobs(cfg: EvalConfig, checkpoint: Path | None = None, trained_env: EnvConfig | None = None) -> list[Job]:
    where = (
        cfg.timespace_demand or cfg.demand[-1],
        cfg.timespace_seed if cfg.timespace_seed is not None else cfg.seeds[0],
    )
    drawn = {cfg.timespace_policy or cfg.policies[0], cfg.timespace_compare} - {None}
    return [
        Job(
            policy,
            demand,
            seed,
            cfg.episodes,
            policy_env(policy, demand, cfg.env, trained_env),
            str(checkpoint) if policy in TRAINED_POLICIES else None,
            record=policy in drawn and (demand, seed) == where,
            rules=cfg.rules,
        )
        for policy in cfg.policies
        for demand in cfg.demand
        for seed in cfg.seeds
    ]


def evaluate(cfg: EvalConfig | Sequence[str] | None = None) -> list[dict]:
    """Run the evaluation of ``cfg`` (an :class:`EvalConfig` or command-line style overrides such as
    ``["policies=[lc2013,always_merge]", "seeds=[1,2]", "demand=[high]"]``); write the files of
    the module docstring to ``out_dir``, print the summary table and return the rows of
    ``results.csv`` (dicts with the keys of :data:`ROW_KEYS`)."""
    cfg = cfg if isinstance(cfg, EvalConfig) else compose_eval(cfg)
    checkpoint = trained_env = None
    if set(TRAINED_POLICIES) & set(cfg.policies):
        checkpoint = checkpoint_path(cfg)
        trained_env = checkpoint_env(checkpoint)
        for note in _env_notes(cfg.env, trained_env):
            print(note)
    jobs = make_jobs(cfg, checkpoint, trained_env)
    out_dir = _out_dir(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: list[tuple[list[dict], dict | None] | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), unit="job", desc="evaluate", disable=None, dynamic_ncols=True)
    try:
        if cfg.workers == 1:
            for i, job in enumerate(jobs):
                results[i] = run_job(job)
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=cfg.workers, mp_context=get_context("spawn")) as pool:
                futures = {pool.submit(_run_job_in_worker, job): i for i, job in enumerate(jobs)}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.update()
    finally:
        bar.close()
    rows = [row for rs, _ in results for row in rs]
    recorded = {job.policy: (job, res[1]) for job, res in zip(jobs, results) if job.record}
    main = cfg.timespace_policy or cfg.policies[0]
    write_outputs(rows, out_dir, cfg, *recorded.get(main, (None, None)))
    if cfg.timespace_compare and cfg.timespace_compare != main:
        write_time_space(out_dir / f"timespace_{cfg.timespace_compare}", *recorded[cfg.timespace_compare])
    return rows


def _out_dir(cfg: EvalConfig) -> Path:
    if cfg.out_dir:
        return Path(cfg.out_dir)
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not inside a Hydra app (notebooks, tests)
        return Path("outputs") / "evaluate" / time.strftime("%Y-%m-%d_%H-%M-%S")


# -- outputs --------------------------------------------------------------------------------
_DIGITS = {
    "merge_success_rate": 3,
    "mean_speed_mps": 2,
    "mean_travel_time_s": 1,
    "mean_delay_s": 1,
    "throughput_vph": 0,
    "collisions_per_1000_veh": 2,
    "emergency_brakes_per_1000_veh": 2,
}


def _cell(metric: str, mean: float, half: float) -> str:
    d = _DIGITS.get(metric, 2)
    return f"{mean:.{d}f}" if math.isnan(half) else f"{mean:.{d}f} ± {half:.{d}f}"


def summary_markdown(summary: Sequence[dict], metrics: Sequence[str] = HEADLINE_KEYS) -> str:
    """A markdown table of :func:`~merge_rl.evaluation.summary.aggregate` rows: ``mean ± 95% half width``."""
    head = ["policy", "demand", "n", *metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for s in summary:
        cells = [s["policy"], s["demand"], str(s["n"]), *(_cell(m, s[f"{m}_mean"], s[f"{m}_ci95"]) for m in metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, rows: Sequence[dict], keys: Sequence[str]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(keys))
        writer.writeheader()
        writer.writerows(rows)


def write_time_space(stem: Path, job: Job, trajectory: dict) -> None:
    """``<stem>.csv`` and ``<stem>.png``: the recorded episode of ``job`` as a time-space diagram."""
    keys = list(trajectory)
    _write_csv(stem.with_suffix(".csv"), [dict(zip(keys, vals)) for vals in zip(*trajectory.values())], keys)
    e, road = job.env, job.env.road_model
    merge = road.merge_points[-1]
    fig = time_space_diagram(
        trajectory,
        merge_x=merge,
        speed_max=e.speed_limit_mps,
        x_range=(0.0, merge + min(road.length_m - merge, 200.0)),
        title=f"{job.policy}, demand {job.demand}, seed {job.seed} (episode 0)",
    )
    fig.savefig(stem.with_suffix(".png"), dpi=120)
    plt.close(fig)


def write_outputs(
    rows: list[dict], out_dir: Path, cfg: EvalConfig, recorded_job: Job | None = None, trajectory: dict | None = None
) -> None:
    """results.csv/json, summary.csv/md, one comparison PNG per headline metric, the time-space diagram."""
    _write_csv(out_dir / "results.csv", rows, ROW_KEYS)
    (out_dir / "results.json").write_text(json.dumps(rows, indent=1))
    summary = aggregate(rows)
    _write_csv(out_dir / "summary.csv", summary, list(summary[0]))
    table = summary_markdown(summary)
    n_eps = len(cfg.seeds) * cfg.episodes
    note = (
        f"Mean ± half width of the 95% t-interval over {n_eps} episodes per cell "
        f"(seeds {cfg.seeds[0]}..{cfg.seeds[-1]}, {cfg.episodes} episode(s) each, "
        f"{cfg.env.episode_s:g} s horizon).\n"
    )
    (out_dir / "summary.md").write_text(table + "\n" + note)
    for metric in HEADLINE_KEYS:
        fig = comparison_chart(rows, metric, policies=cfg.policies, demands=cfg.demand)
        fig.savefig(out_dir / f"compare_{metric}.png", dpi=120)
        plt.close(fig)
    if recorded_job is not None and trajectory is not None:
        write_time_space(out_dir / "timespace", recorded_job, trajectory)
    print(table)
    print(note)
    print(f"wrote {out_dir}/ (results.csv, summary.csv, summary.md, compare_*.png, timespace.png)")
