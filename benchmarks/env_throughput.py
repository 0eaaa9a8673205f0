"""Env throughput: simulated vehicle-seconds per wall second, MergeEnv vs a raw libsumo loop.

    python benchmarks/env_throughput.py [--seconds 20] [--warmup 3] [--json PATH] [--overrides env.demand=high ...]

Three measurements, each in its own fresh process (libsumo allows one simulation per process):

- raw:      a bare libsumo loop on the same net, route files (same episode seeds), step length and
            command line as the env; each SUMO step reads the simulation subscription, subscribes
            departed vehicles to VEHICLE_VARS and reads getAllSubscriptionResults(), i.e. the same
            data the env reads. A new episode is loaded at the horizon (env.episode_s). This is the
            ceiling: SUMO plus the unavoidable data transfer, no observation, no TorchRL.
- env:      one MergeEnv (merge_rl.make_env) stepped like TorchRL's rollout loop
            (step_and_maybe_reset, auto-reset at the horizon), random actions torch.randint(0, 2, (N,)).
- parallel: ParallelEnv(2, make_env), same loop, one random action per worker.
- collector1 / collector2: the training path, TorchRL's Collector over one env in-process vs
            MultiSyncCollector over two worker processes (one SUMO each), with the attention actor.

Each runs a short warm-up (SUMO start, net build, worker spawn), then a fixed wall-clock budget.
The figure of merit is simulated vehicle-seconds per wall second = sum over SUMO steps of
(vehicles in the network x step length) / wall time: it is what a training run consumes and it
weighs steps by traffic, so a fast but empty simulation does not look good. For the env it is
approximated from ("next", "metrics")["vehicles"] (count at the end of each decision step) x
action_interval_s; the raw loop reports both the exact sum and this same approximation.
Decision steps/s and SUMO steps/s are reported too. Targets: env/raw >= 0.5, parallel/env >= 1.7
(on a machine with >= 2 free cores). Other load on the machine skews all three; the load average
is printed.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path


class Window:
    """A warm-up, then a measured wall-clock window; the counters restart when measuring starts."""

    def __init__(self, warmup, seconds, **zero):
        self.zero, self.c, self.seconds = zero, dict(zero), seconds
        self.t_measure, self.t0, self.wall = time.perf_counter() + warmup, None, 0.0

    def done(self) -> bool:
        """Call after counting each step: True once the measured window is over."""
        t = time.perf_counter()
        if self.t0 is None:
            if t >= self.t_measure:
                self.t0, self.c = t, dict(self.zero)
            return False
        self.wall = t - self.t0
        return self.wall >= self.seconds


def _decision_rates(w: Window, ec) -> dict:
    d = w.c["decisions"] / w.wall
    return dict(
        wall_s=w.wall,
        sumo_steps_per_s=d * ec.steps_per_action,
        decisions_per_s=d,
        veh_s_per_s=w.c["vehicles"] * ec.action_interval_s / w.wall,
    )


def run_raw(overrides, warmup, seconds):
    import libsumo
    from libsumo import constants as tc

    from merge_rl import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.envs.merge_env import episode_seed
    from merge_rl.envs.sumo_session import VEHICLE_VARS, SumoOptions, sumo_command
    from merge_rl.scenario import write_routes

    # the simulation variables the env subscribes to (libsumo's names of its constants)
    departed_ids, events = (
        tc.VAR_DEPARTED_VEHICLES_IDS,
        [
            tc.VAR_DEPARTED_VEHICLES_IDS,
            tc.VAR_ARRIVED_VEHICLES_IDS,
            tc.VAR_TELEPORT_STARTING_VEHICLES_IDS,
            tc.VAR_COLLIDING_VEHICLES_IDS,
        ],
    )

    cfg = compose(overrides)
    ec = cfg.env
    env = MergeEnv(ec, seed=cfg.seed)  # SUMO not started: only for env.demand, env.road and its episode seeds
    cmd = sumo_command(
        SumoOptions(
            net_file=env.road.net_file,
            step_length_s=ec.step_length_s,
            time_to_teleport_s=ec.time_to_teleport_s,
            collision_action=getattr(ec.collision_action, "value", ec.collision_action),
            emergency_decel_mps2=ec.emergency_decel_mps2,
            extra_args=tuple(ec.sumo_extra_args),
        )
    )
    workdir = Path(tempfile.mkdtemp(prefix="merge_rl_bench_"))
    dt, k, horizon = ec.step_length_s, ec.steps_per_action, ec.episode_s - 1e-6
    episodes = itertools.count()

    def new_episode(first):
        seed = episode_seed(cfg.seed, next(episodes))  # the env's episode seeds after set_seed(cfg.seed)
        route = write_routes(env.demand, seed, workdir / f"routes_{seed}.rou.xml", env.road)
        args = [*cmd[1:], "--route-files", str(route), "--seed", str(seed)]
        libsumo.start([cmd[0], *args]) if first else libsumo.load(args)
        libsumo.simulation.subscribe(events)
        route.unlink()

    new_episode(True)
    w = Window(warmup, seconds, sumo_steps=0, veh_s=0.0, veh_s_approx=0.0)
    while True:
        c = w.c
        libsumo.simulationStep()
        res = libsumo.simulation.getSubscriptionResults()
        for vid in res[departed_ids]:
            libsumo.vehicle.subscribe(vid, VEHICLE_VARS)
        veh = libsumo.vehicle.getAllSubscriptionResults()
        now = libsumo.simulation.getTime()
        c["sumo_steps"] += 1
        c["veh_s"] += len(veh) * dt
        if c["sumo_steps"] % k == 0:
            c["veh_s_approx"] += len(veh) * ec.action_interval_s
        if now >= horizon:
            new_episode(False)
        if w.done():
            break
    libsumo.close()
    c, wall = w.c, w.wall
    return dict(
        wall_s=wall,
        sumo_steps_per_s=c["sumo_steps"] / wall,
        decisions_per_s=c["sumo_steps"] / k / wall,
        veh_s_per_s=c["veh_s"] / wall,
        veh_s_per_s_approx=c["veh_s_approx"] / wall,
    )


def run_env(overrides, warmup, seconds, workers=0):
    import torch

    from merge_rl import compose, make_env
    from merge_rl.envs import metrics_dict

    torch.set_num_threads(1)
    cfg = compose(overrides)
    if workers:
        from torchrl.envs import ParallelEnv

        env = ParallelEnv(workers, functools.partial(make_env, list(overrides)), mp_start_method="spawn")
        env.set_seed(cfg.seed)  # distinct episode seeds per worker
        shape = (workers, cfg.env.max_agents)
    else:
        env = make_env(overrides)
        shape = (cfg.env.max_agents,)
    td = env.reset()
    w = Window(warmup, seconds, decisions=0, vehicles=0.0)
    while True:
        td["agents", "action"] = torch.randint(0, 2, shape)
        out, td = env.step_and_maybe_reset(td)
        w.c["decisions"] += max(1, workers)
        w.c["vehicles"] += float(metrics_dict(out["next", "metrics"])["vehicles"].sum())
        if w.done():
            break
    env.close()
    return _decision_rates(w, cfg.env)


def run_collector(overrides, warmup, seconds, workers=1):
    """The training path: TorchRL's Collector (1 env, in-process) or MultiSyncCollector (one env
    per worker process), with the (untrained) attention actor of the training run."""
    import torch
    from torchrl.collectors import Collector, MultiSyncCollector

    from merge_rl import compose, make_env
    from merge_rl.envs import MergeEnv, metrics_dict
    from merge_rl.objectives import build_learner

    torch.set_num_threads(1)
    cfg = compose(overrides)
    policy, _ = build_learner(cfg, MergeEnv(cfg.env))
    env_fn = functools.partial(make_env, list(overrides))
    frames = 300 * workers
    kw = dict(frames_per_batch=frames, total_frames=-1)
    if workers == 1:
        col = Collector(env_fn(), policy, auto_register_policy_transforms=False, **kw)
    else:
        col = MultiSyncCollector([env_fn] * workers, policy, cat_results="stack", **kw)
    col.set_seed(cfg.seed)
    w = Window(warmup, seconds, decisions=0, vehicles=0.0)
    for batch in col:
        w.c["decisions"] += batch.numel()
        w.c["vehicles"] += float(metrics_dict(batch["next", "metrics"])["vehicles"].sum())
        if w.done():
            break
    col.shutdown()
    return _decision_rates(w, cfg.env)


# "collector2" (MultiSyncCollector, 2 workers) hung inside this script's spawned measuring
# process in our one try; it is kept selectable (--only collector2) but not run by default.
VARIANTS = ("raw", "env", "parallel", "collector1", "collector2")
DEFAULT = ("raw", "env", "parallel", "collector1")


def _worker(queue, kind, overrides, warmup, seconds):
    try:
        fn = {
            "raw": run_raw,
            "env": run_env,
            "parallel": functools.partial(run_env, workers=2),
            "collector1": run_collector,
            "collector2": functools.partial(run_collector, workers=2),
        }[kind]
        queue.put(fn(overrides, warmup, seconds))
    except BaseException as exc:  # report, do not hang the parent
        queue.put({"error": f"{type(exc).__name__}: {exc}"})


def measure(kind, overrides, warmup, seconds):
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_worker, args=(queue, kind, overrides, warmup, seconds))
    proc.start()
    result = queue.get()  # before join: a full queue would block the child's exit
    proc.join()
    return result


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="measured wall time per variant [s]")
    p.add_argument("--warmup", type=float, default=3.0, help="unmeasured wall time first [s]")
    p.add_argument("--overrides", nargs="*", default=[], help="config overrides, e.g. env.demand=high")
    p.add_argument("--only", nargs="*", default=list(DEFAULT), choices=VARIANTS)
    p.add_argument("--json", type=Path, help="write the results to this file")
    a = p.parse_args(argv)

    from merge_rl import compose

    ec = compose(a.overrides).env
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"config: step_length_s={ec.step_length_s} action_interval_s={ec.action_interval_s} "
        f"(steps_per_action={ec.steps_per_action}) episode_s={ec.episode_s} demand={ec.demand} "
        f"({ec.flow_vph:g} veh/h) max_agents={ec.max_agents} backend={getattr(ec.backend, 'value', ec.backend)}"
    )
    print(
        f"budget: {a.warmup:g} s warm-up + {a.seconds:g} s measured per variant, each in a fresh process; "
        f"cpus={os.cpu_count()} load1={load:.2f} overrides={a.overrides}"
    )
    results = {}
    for kind in a.only:
        results[kind] = r = measure(kind, a.overrides, a.warmup, a.seconds)
        if "error" in r:
            print(f"{kind}: FAILED {r['error']}")

    ok = {k: r for k, r in results.items() if "error" not in r}
    print(f"\n{'variant':<12}{'veh-s/s':>12}{'decisions/s':>14}{'SUMO steps/s':>15}")
    for kind, r in ok.items():
        print(f"{kind:<12}{r['veh_s_per_s']:>12.0f}{r['decisions_per_s']:>14.1f}{r['sumo_steps_per_s']:>15.1f}")
    print(
        "env/parallel veh-s ~ metrics['vehicles'] at each decision end x action_interval_s"
        + (f"; raw counted that way: {ok['raw']['veh_s_per_s_approx']:.0f} (used for env/raw)" if "raw" in ok else "")
    )
    ratios = {}
    if "raw" in ok and "env" in ok:
        ratios["env/raw"] = ok["env"]["veh_s_per_s"] / ok["raw"]["veh_s_per_s_approx"]  # same counting method
        ratios["env/raw sumo steps"] = ok["env"]["sumo_steps_per_s"] / ok["raw"]["sumo_steps_per_s"]
    if "env" in ok and "parallel" in ok:
        ratios["parallel/env"] = ok["parallel"]["veh_s_per_s"] / ok["env"]["veh_s_per_s"]
        ratios["parallel/env decisions"] = ok["parallel"]["decisions_per_s"] / ok["env"]["decisions_per_s"]
    if "collector1" in ok and "collector2" in ok:
        ratios["collector 2 workers / 1"] = ok["collector2"]["veh_s_per_s"] / ok["collector1"]["veh_s_per_s"]
    targets = {"env/raw": 0.5, "parallel/env": 1.7, "collector 2 workers / 1": 1.7}
    for name, v in ratios.items():
        t = targets.get(name)
        print(f"{name:<24}{v:6.2f}" + (f"   (target >= {t}: {'ok' if v >= t else 'BELOW'})" if t else ""))
    cells = [f"{k} {ok[k]['veh_s_per_s']:.0f}" for k in VARIANTS if k in ok]
    print(
        f"\nREADME: env throughput ({ec.demand} demand, step {ec.step_length_s} s, decision {ec.action_interval_s} s, "
        f"{os.cpu_count()} cpus): {' / '.join(cells)} vehicle-s per wall s; "
        + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items() if k in targets)
    )
    if a.json:
        config = dict(
            step_length_s=ec.step_length_s,
            action_interval_s=ec.action_interval_s,
            episode_s=ec.episode_s,
            demand=ec.demand,
            flow_vph=ec.flow_vph,
            overrides=a.overrides,
        )
        a.json.write_text(
            json.dumps(
                dict(config=config, cpus=os.cpu_count(), load1=load, seconds=a.seconds, results=results, ratios=ratios),
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
