"""Upper bounds of the config's sizes and rates, from the road and from this machine.

A size the road cannot hold (more AV slots than cars fit on the approach, more neighbours than fit
in the observation range) or the machine cannot hold (a batch, a model or worker processes beyond
its memory) is refused by :mod:`merge_rl.config` in one line naming the field, before any process
starts, instead of ending in a ``MemoryError`` from a worker or the kernel's OOM killer a minute in.

The memory figures are estimates of what has to be allocated, so a refusal means it does not fit;
a config that passes may still be tight. Measured on this project's env (torch 2.13, libsumo 1.28):
a collector worker process holds 470 MB resident; a training frame of ``N`` slots and ``K``
neighbours, observation and next observation, actions, log-probabilities and targets, is
``142 + N (86 + 34 K)`` bytes (4,782 B at the default N = 16, K = 6); POCA's actor + critic hold
about ``26 h^2`` parameters at width ``h`` (MAPPO / IPPO about 20 h^2). A minibatch's activations
are, for MAPPO / IPPO, at least one float32 layer of width ``h`` per agent and neighbour. For POCA
they are fitted to the peak resident set of ``benchmarks/scale_agents.py``'s update processes on
the motorway (``benchmarks/results/scale_agents_memory*.json``, ``docs/throughput.md``: 2.48 GiB at
128 slots, 5.35 GiB at 256, 4.05 GiB at 256 with ``algo.checkpoint_counterfactual``, minibatches
of 256 steps, ``h`` = 64, 4 heads, ``K`` = 6) as the batch's copies, the model and one process
(counted below) plus two terms, with every slot active:

* ``AGENT_BYTES`` = 96 B per (agent, entity) and unit of width, ``96 h (K + 1)`` per agent of a
  minibatch step (the actor and the critic's two encoders over the agent and its ``K``
  neighbours, their gradients and transients: 43 kB at the fit);
* ``PAIR_BYTES`` = 115 B per pair of agents at ``h`` = 64, scaled with ``h`` (POCA's
  counterfactual sets: what their backward keeps, ``benchmarks/critic_saved_bytes.py``: 36 B of
  ``heads``-wide exponentials and a mask per pair of active agents and 473 B per pair of a deciding
  agent and a member of its set, with the transients); ``PAIR_BYTES_CHECKPOINTED`` = 32 B with
  ``algo.checkpoint_counterfactual`` (the sets recomputed in the backward).

Three constants for three peaks: they match those by construction (``tests/test_limits.py`` keeps
them within 10%); elsewhere they are an extrapolation. The deciding agents per step are not known
before a run: the fit holds for the motorway's share of them (2,910 deciding pairs of 63,878 per
step at 256 slots); a road where many more agents decide at once needs more per pair.

The road: the generated demand's vehicle types are SUMO's passenger defaults (length 5 m, minGap
2.5 m, Krauss tau 1 s; ``merge_rl/scenario/demand.py`` sets none of them), except what the human
drivers (``env.drivers``, :mod:`merge_rl.scenario.drivers`) set: of theirs, the bounds read tau, the
shorter of theirs and the AVs' 1 s (a shorter headway both takes more cars per entry lane and needs
shorter SUMO steps).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from merge_rl.errors import ConfigError

GiB = 1024**3
VEHICLE_LENGTH_M = 5.0  # SUMO's default passenger car
MIN_GAP_M = 2.5  # SUMO's default standstill gap
TAU_S = 1.0  # SUMO's default Krauss reaction time (desired time headway)
SUMO_MIN_STEP_S = 0.001  # SUMO keeps time in milliseconds ("the minimum step-length is 0.001")
WORKER_BYTES = 0.5 * GiB  # one process with torch, libsumo and the env (measured 470 MB resident)
BATCH_COPIES = 3  # the collector's output, the stacked batch with its targets, the replay buffer's copy


def machine_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. a SLURM or container allocation)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def machine_memory() -> int:
    """Bytes of memory this process may use: physical memory, or a smaller cgroup limit."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**62  # unknown (Windows): no machine bound
    for limit in (Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory/memory.limit_in_bytes")):
        try:
            text = limit.read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


def road_slots(road) -> int:
    """AVs that can be in the controlled zone at once: every zone lane bumper to bumper (no gap at all)."""
    return sum(int(lane.length // VEHICLE_LENGTH_M) for lane in road.zone_lanes)


def parallel_lanes(road) -> int:
    """The most zone lanes side by side at any point of the road."""
    zone = road.zone_lanes
    return max(sum(1 for o in zone if o.s0 <= lane.s0 + 1e-6 < o.s0 + o.length) for lane in zone)


def road_neighbours(neighbour_range_m: float, lanes: int = 2) -> int:
    """Other vehicles within +-range of an AV on ``lanes`` lanes, bumper to bumper (the ego excluded)."""
    return lanes * (int(2 * neighbour_range_m // VEHICLE_LENGTH_M) + 1) - 1


def drivers_tau_s(env) -> float:
    """The shortest desired time headway tau of the generated vehicles: the AVs' (SUMO's default) and
    the human drivers' (``env.drivers``; None: SUMO's default)."""
    drivers = getattr(env, "drivers", None)
    return TAU_S if drivers is None else min(TAU_S, drivers.tau_s)


def entry_capacity_vph(speed_limit_mps: float, lanes: int = 2, tau_s: float = TAU_S) -> float:
    """Vehicles per hour ``lanes`` entry lanes can take at the speed limit: SUMO inserts each lane's
    vehicles ``tau + (length + minGap) / v`` seconds apart (Krauss' safe headway)."""
    v = speed_limit_mps
    return lanes * 3600.0 * v / (v * tau_s + VEHICLE_LENGTH_M + MIN_GAP_M)


def frame_bytes(max_agents: int, max_neighbours: int) -> int:
    """Bytes of one training frame (measured; see the module docstring)."""
    return 142 + max_agents * (86 + 34 * max_neighbours)


def model_bytes(hidden: int) -> int:
    """Lower estimate: parameters, gradients and Adam's two moments (4 x 4 bytes per parameter,
    >= 20 h^2 parameters)."""
    return 16 * 20 * hidden**2


AGENT_BYTES = 96  # POCA: per (agent, entity) and unit of width h in a minibatch (fitted, module docstring)
PAIR_BYTES = 115  # POCA: per pair of agents at h = 64, the counterfactual sets saved (fitted)
PAIR_BYTES_CHECKPOINTED = 32  # the same with algo.checkpoint_counterfactual (fitted)


def activation_bytes(hidden: int, minibatch_size: int, max_agents: int, max_neighbours: int) -> int:
    """Lower estimate: one float32 layer of width ``hidden`` over a minibatch's agents and neighbours."""
    return 4 * minibatch_size * max_agents * (max_neighbours + 1) * hidden


def agent_bytes(hidden: int, minibatch_size: int, max_agents: int, max_neighbours: int) -> int:
    """POCA's per-agent activations in a minibatch: ``AGENT_BYTES h (K + 1)`` per slot (module docstring)."""
    return AGENT_BYTES * minibatch_size * max_agents * (max_neighbours + 1) * hidden


def counterfactual_bytes(hidden: int, minibatch_size: int, max_agents: int, checkpointed: bool = False) -> int:
    """POCA's counterfactual sets in a minibatch: ``PAIR_BYTES`` (``PAIR_BYTES_CHECKPOINTED`` with
    ``checkpointed``) per pair of slots at ``h`` = 64, scaled with ``hidden``, every slot active
    (``max_agents^2`` pairs per step; measured, module docstring)."""
    pair = PAIR_BYTES_CHECKPOINTED if checkpointed else PAIR_BYTES
    return pair * hidden * minibatch_size * max_agents**2 // 64


def gib(n: float) -> str:
    return f"{n / GiB:.1f} GiB" if n < 1000 * GiB else f"{n / GiB:.3g} GiB"


def floor2(x: float) -> float:
    """``x`` rounded down to 2 decimals (a suggested fractional value that still fits)."""
    return math.floor(x * 100) / 100


# ---------------------------------------------------------------------------------------------
# the checks, called by the dataclasses' validation in merge_rl.config (one ConfigError each)
# ---------------------------------------------------------------------------------------------
def _refuse(name: str, msg: str, value) -> None:
    raise ConfigError(f"{name} {msg}, got {value!r}")


def check_env(env, road, prefix: str = "env") -> None:
    """Rates and sizes of :class:`~merge_rl.config.EnvConfig` against its ``road`` and the machine."""
    L, v, tau = road.approach_length_m, env.speed_limit_mps, drivers_tau_s(env)
    if env.step_length_s < SUMO_MIN_STEP_S:
        _refuse(
            f"{prefix}.step_length_s",
            f"must be >= {SUMO_MIN_STEP_S} s (SUMO keeps time in milliseconds)",
            env.step_length_s,
        )
    if env.step_length_s > tau:
        _refuse(
            f"{prefix}.step_length_s",
            f"must be <= the drivers' reaction time tau = {tau:g} s (longer "
            "SUMO steps make Krauss car-following collide)",
            env.step_length_s,
        )
    for lane_id, section in road.merge_sections.items():
        crossing = section / v
        if env.action_interval_s > crossing:
            _refuse(
                f"{prefix}.action_interval_s",
                f"must be <= {crossing:g} s, the time to cross the {section:g} m "
                f"along which lane {lane_id!r} can merge at {v:g} m/s (else an AV may pass the merge without "
                "one decision): shorten the decision or lengthen that lane",
                env.action_interval_s,
            )
    if env.episode_s < env.action_interval_s:
        _refuse(
            f"{prefix}.episode_s",
            f"must be >= env.action_interval_s={env.action_interval_s:g} (one decision)",
            env.episode_s,
        )
    if env.flow_segment_s < env.step_length_s:
        _refuse(
            f"{prefix}.flow_segment_s",
            f"must be >= env.step_length_s={env.step_length_s:g} (a demand rate cannot change within a SUMO step)",
            env.flow_segment_s,
        )
    if env.neighbour_range_m > road.length_m:
        _refuse(
            f"{prefix}.neighbour_range_m",
            f"must be <= {road.length_m:g} m, the length of the road",
            env.neighbour_range_m,
        )
    for name in ("stuck_distance_m", "reward.merge_threshold_m"):
        value = env.stuck_distance_m if name == "stuck_distance_m" else env.reward.merge_threshold_m
        if value > L:
            _refuse(
                f"{prefix}.{name}",
                f"must be <= {L:g} m, the road's approach to its merge point (a distance to the merge point)",
                value,
            )
    if env.route_file is None:  # the generated demand: SUMO's passenger cars
        slots, lanes = road_slots(road), parallel_lanes(road)
        seen = road_neighbours(env.neighbour_range_m, lanes)
        if env.max_agents > slots:
            _refuse(
                f"{prefix}.max_agents",
                f"must be <= {slots}, the cars that fit bumper to bumper on the road's "
                f"zone lanes ({VEHICLE_LENGTH_M:g} m each)",
                env.max_agents,
            )
        if env.max_neighbours > seen:
            _refuse(
                f"{prefix}.max_neighbours",
                f"must be <= {seen}, the other cars that fit bumper to bumper within "
                f"+-{env.neighbour_range_m:g} m on {lanes} lanes ({VEHICLE_LENGTH_M:g} m each)",
                env.max_neighbours,
            )
        entries = len(road.entry_lanes)
        cap = entry_capacity_vph(v, entries, tau)
        for level, vph in env.demand_levels_vph.items():
            if vph > cap:
                _refuse(
                    f"{prefix}.demand_levels_vph.{level}",
                    f"must be <= {cap:.0f} veh/h, what the {entries} entry "
                    f"lanes take at {v:g} m/s (one car per {tau:g} s + {VEHICLE_LENGTH_M + MIN_GAP_M:g} m / v "
                    "per lane)",
                    vph,
                )
    steps = math.ceil(env.episode_s / env.action_interval_s)
    need, have = steps * frame_bytes(env.max_agents, env.max_neighbours), machine_memory()
    if need > have / 2:
        _refuse(
            f"{prefix}.episode_s",
            f"must be shorter: one episode of {steps} decisions is {gib(need)} of "
            f"frames (evaluation keeps whole episodes), over half of this machine's {gib(have)}",
            env.episode_s,
        )


def check_local_workers(name: str, workers: int) -> None:
    """``workers`` SUMO processes beside this one must fit in memory (0.5 GiB each)."""
    have = machine_memory()
    most = max(1, int(have // WORKER_BYTES) - 1)
    if workers > most:
        _refuse(
            name,
            f"must be <= {most}: each SUMO worker process holds {gib(WORKER_BYTES)} and this machine has {gib(have)}",
            workers,
        )


def check_collector(c) -> None:
    """:class:`~merge_rl.config.CollectorConfig` against this machine (a joined Ray cluster is checked
    against its own resources when Ray is up, in :func:`merge_rl.training.collection.check_ray_fit`)."""
    if c.backend == "ray" and c.address is None and c.ray_num_cpus is None:  # a local cluster of all our CPUs
        cpus, asked = machine_cpus(), c.workers * c.cpus_per_worker
        if asked > cpus + 1e-9:
            raise ConfigError(
                f"collector.workers x collector.cpus_per_worker = {c.workers} x {c.cpus_per_worker:g} = {asked:g} "
                f"CPUs do not fit this machine's {cpus} CPUs (the Ray cluster started here): lower "
                f"collector.workers, or share CPUs with a fractional collector.cpus_per_worker="
                f"{floor2(cpus / c.workers):g}"
            )
    if c.backend == "local" or c.address is None:  # the workers run on this machine
        check_local_workers("collector.workers", c.workers)


def check_training(cfg) -> None:
    """Sizes that only make sense together: batch vs minibatch vs run, and their memory."""
    c, a, env = cfg.collector, cfg.algo, cfg.env
    if a.minibatch_size > c.frames_per_batch:
        _refuse(
            "algo.minibatch_size",
            f"must be <= collector.frames_per_batch={c.frames_per_batch} (a minibatch is drawn from one batch)",
            a.minibatch_size,
        )
    if c.total_frames < c.frames_per_batch:
        _refuse(
            "collector.total_frames",
            f"must be >= collector.frames_per_batch={c.frames_per_batch} (at least one iteration)",
            c.total_frames,
        )
    frame = frame_bytes(env.max_agents, env.max_neighbours)
    batch = BATCH_COPIES * c.frames_per_batch * frame
    model = model_bytes(cfg.model.hidden)
    width = min(cfg.model.hidden, cfg.model.neighbour_hidden or cfg.model.hidden)
    pairs = a.name == "poca"  # the counterfactual baselines' sets
    checkpointed = bool(getattr(a, "checkpoint_counterfactual", False))

    def minibatch(value: int, checkpointed: bool = checkpointed) -> int:  # a minibatch's activations
        if not pairs:
            return activation_bytes(width, value, env.max_agents, env.max_neighbours)
        own = agent_bytes(cfg.model.hidden, value, env.max_agents, env.max_neighbours)
        return own + counterfactual_bytes(cfg.model.hidden, value, env.max_agents, checkpointed)

    activations = minibatch(a.minibatch_size)
    processes = ((c.workers if c.backend == "local" or c.address is None else 0) + 1) * WORKER_BYTES
    have = machine_memory()
    if batch + model + activations + processes > have:
        parts = {
            "collector.frames_per_batch": (batch, c.frames_per_batch),
            "model.hidden": (model, cfg.model.hidden),
            "algo.minibatch_size": (activations, a.minibatch_size),
        }
        name = max(parts, key=lambda k: parts[k][0])
        rest = batch + model + activations + processes - parts[name][0]

        def need(value: int) -> int:  # the named part at ``value``, the others as they are
            if name == "collector.frames_per_batch":
                return BATCH_COPIES * value * frame
            if name == "model.hidden":
                return model_bytes(value)
            return minibatch(value)

        low, high = 0, parts[name][1]  # the largest value that fits: need(low) fits, need(high) does not
        while high - low > 1:
            mid = (low + high) // 2
            low, high = (mid, high) if rest + need(mid) <= have else (low, mid)
        fits = f"{name} <= {low} fits" if low else f"no {name} fits beside the rest"
        if pairs and not checkpointed and batch + model + minibatch(a.minibatch_size, True) + processes <= have:
            fits += ", or algo.checkpoint_counterfactual=true at this size"
        pair_note = (
            f", of which POCA's counterfactual sets {gib(counterfactual_bytes(cfg.model.hidden, a.minibatch_size, env.max_agents, checkpointed))} (env.max_agents^2 pairs per step)"
            if pairs
            else ""
        )
        _refuse(
            name,
            f"is too large for this machine's {gib(have)} ({fits}): the batch needs {gib(batch)} "
            f"({BATCH_COPIES} copies of {c.frames_per_batch} frames of {frame} B: env.max_agents="
            f"{env.max_agents} x env.max_neighbours={env.max_neighbours}), the model {gib(model)} "
            f"(model.hidden={cfg.model.hidden}), a minibatch's activations {gib(activations)} "
            f"(algo.minibatch_size={a.minibatch_size}{pair_note}), the processes {gib(processes)}",
            parts[name][1],
        )
