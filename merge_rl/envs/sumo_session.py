"""One SUMO simulation: the command line, start/load, subscriptions, stepping, close.

The only module that imports libsumo / traci (lazily, on first start). libsumo runs in-process
and allows one simulation per process, so a second live libsumo session in the same process is
refused with a message pointing at ``ParallelEnv`` or ``env.backend=traci``.

Data comes from subscriptions, not per-vehicle queries: every vehicle is subscribed once, when it
departs, to ``VEHICLE_VARS``; the simulation itself is subscribed to the per-step id lists
(departed, arrived, colliding, teleporting). ``advance(n)`` steps SUMO ``n`` times and returns the
events of those steps; ``vehicles()`` returns the latest ``{id: {var: value}}``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from merge_rl.errors import ConfigError
from merge_rl.scenario.network import sumo_binary

# TraCI variable ids (traci/constants.py); kept here so the module imports without SUMO.
VAR_SPEED = 0x40
VAR_POSITION = 0x42
VAR_ROAD_ID = 0x50
VAR_LANE_INDEX = 0x52
VAR_LANE_ID = 0x51
VAR_LANEPOSITION = 0x56
VAR_TIMELOSS = 0x8C
# the lane and the position along it give the route coordinate (merge_rl.scenario.road); "" while teleporting
VEHICLE_VARS = (VAR_LANE_ID, VAR_LANEPOSITION, VAR_SPEED, VAR_TIMELOSS)
_DEPARTED_IDS = 0x74
_ARRIVED_IDS = 0x7A
_TELEPORT_START_IDS = 0x76
_COLLIDING_IDS = 0x81

_LIBSUMO_OWNER: "SumoSession | None" = None


class SumoError(RuntimeError):
    """SUMO failed; the message names the episode seed and simulation time."""


@dataclass
class StepEvents:
    """What happened during one ``advance`` (possibly several SUMO steps)."""

    departed: list[str] = field(default_factory=list)
    arrived: list[str] = field(default_factory=list)
    teleported: list[str] = field(default_factory=list)
    colliding: set[str] = field(default_factory=set)
    # SUMO's collisions of these steps by where they happened: "junction" (inside a junction, checked with
    # --collision.check-junctions) or "lane" (on a lane: rear-end, lane change, ...), as ``(type, lane, speeds)``
    collisions: list[tuple[str, str, float, float]] = field(default_factory=list)
    depart_times: dict[str, float] = field(default_factory=dict)
    arrive_times: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SumoOptions:
    net_file: str
    step_length_s: float = 0.5
    time_to_teleport_s: float = 120.0
    collision_action: str = "remove"
    emergency_decel_mps2: float = 4.5
    gui: bool = False
    extra_args: tuple[str, ...] = ()


def sumo_command(opts: SumoOptions) -> list[str]:
    """The SUMO command line, built in one place (route file and seed are added per episode)."""
    binary = sumo_binary("sumo-gui" if opts.gui else "sumo")
    return [
        binary,
        "--net-file",
        opts.net_file,
        "--step-length",
        str(opts.step_length_s),
        "--time-to-teleport",
        str(opts.time_to_teleport_s),
        # physical contact only
        "--collision.mingap-factor",
        "0",
        "--collision.action",
        opts.collision_action,
        "--collision.check-junctions",
        "true",
        # SUMO's emergency-braking statistic counts decelerations >= threshold * emergencyDecel (9 m/s^2)
        "--emergencydecel.warning-threshold",
        str(opts.emergency_decel_mps2 / 9.0),
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        *opts.extra_args,
    ]


@functools.lru_cache(maxsize=32)
def check_sumo_args(opts: SumoOptions, timeout_s: float = 30.0) -> None:
    """Run the ``sumo`` binary once on ``opts``' command line (an empty route file, the per-episode
    options included) so that ``extra_args`` it refuses are one error before any worker starts,
    not "Could not parse commandline options." from every worker's first reset. Raises
    :class:`merge_rl.errors.ConfigError` naming ``env.sumo_extra_args`` and SUMO's own reason;
    cached, so repeated checks of the same options cost nothing."""
    with tempfile.TemporaryDirectory(prefix="merge_rl_check_") as tmp:
        routes = Path(tmp) / "empty.rou.xml"
        routes.write_text("<routes/>\n")
        cmd = [*sumo_command(dataclasses.replace(opts, gui=False)), "--route-files", str(routes), "--seed", "0"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:  # it parsed the options and simulates: accepted
            return
    if proc.returncode != 0:
        raise ConfigError(
            f"env.sumo_extra_args=[{', '.join(opts.extra_args)}]: SUMO refused them: "
            f"{sumo_error_line(proc.stderr + proc.stdout) or f'exit status {proc.returncode}'}"
        )


def sumo_error_line(output: str) -> str:
    """SUMO's own reason in its output, on one line ("" if none): its ``Error:`` messages with their
    continuation lines, without the generic "Could not parse commandline options."."""
    lines, keep = [], False
    for line in output.splitlines():
        if line.startswith("Error: "):
            keep, line = True, line[len("Error: ") :]
        elif line.startswith(("Warning: ", "Quitting")) or not line.startswith(" "):
            keep = False
        text = line.strip()
        if keep and text and text not in ("Could not parse commandline options.", "Possible synonymes:"):
            lines.append(text)
    return " ".join(lines)


class SumoSession:
    """A lazily started SUMO, reloaded (not restarted) between episodes."""

    def __init__(
        self, options: SumoOptions, backend: str = "libsumo", depart_lane_change_modes: dict[str, int] | None = None
    ) -> None:
        self.options = options
        # id prefix -> lane-change mode applied in the very step a vehicle departs, before
        # SUMO's own model can act on it (e.g. {"av.": 512})
        self.depart_lane_change_modes = dict(depart_lane_change_modes or {})
        self.backend = backend
        self.command = sumo_command(options)
        self.api = None
        self.seed: int | None = None
        self._last_time = 0.0  # sim time at the last ``time`` read: names the time of a fault SUMO can't report
        self._label = f"merge_rl_{os.getpid()}_{id(self)}"

    # -- lifecycle -----------------------------------------------------------------------
    def use_network(self, net_file: str) -> None:
        """Load ``net_file`` from the next :meth:`reset` on (a reload, not a restart)."""
        if net_file != self.options.net_file:
            self.options = dataclasses.replace(self.options, net_file=net_file)
            self.command = sumo_command(self.options)

    def reset(self, route_file: Path, seed: int, extra: tuple[str, ...] = ()) -> None:
        """Start SUMO (first call) or load a new episode with ``route_file`` and ``seed``."""
        args = [*self.command[1:], "--route-files", str(route_file), "--seed", str(int(seed)), *extra]
        self.seed = int(seed)
        self._last_time = 0.0
        try:
            if self.api is None:
                self._start([self.command[0], *args])
            else:
                self.api.load(args)
            self.api.simulation.subscribe([_DEPARTED_IDS, _ARRIVED_IDS, _TELEPORT_START_IDS, _COLLIDING_IDS])
        except SumoError:
            raise
        except Exception as exc:  # libsumo.TraCIException, traci.FatalTraCIError, ...
            self.api = None
            self._release()
            raise SumoError(f"SUMO failed to start (seed {seed}): {exc}") from exc

    def _start(self, cmd: list[str]) -> None:
        global _LIBSUMO_OWNER
        if self.backend == "libsumo":
            if _LIBSUMO_OWNER is not None and _LIBSUMO_OWNER is not self:
                raise SumoError(
                    "libsumo runs one simulation per process and another env holds it: close() it first, "
                    "batch with ParallelEnv / multi-process collectors, or set env.backend=traci"
                )
            import libsumo

            libsumo.start(cmd)
            self.api = libsumo
            _LIBSUMO_OWNER = self
        else:
            import traci

            traci.start(cmd, label=self._label)
            self.api = traci.getConnection(self._label)

    def _release(self) -> None:
        global _LIBSUMO_OWNER
        if _LIBSUMO_OWNER is self:
            _LIBSUMO_OWNER = None

    def close(self) -> None:
        """Close SUMO; safe to call twice."""
        if self.api is not None:
            try:
                self.api.close()
            except Exception:
                pass
            self.api = None
        self._release()

    # -- stepping ------------------------------------------------------------------------
    @property
    def time(self) -> float:
        self._last_time = t = self.api.simulation.getTime()
        return t

    def advance(self, n_steps: int) -> StepEvents:
        """Step SUMO ``n_steps`` times; subscribe newly departed vehicles; return the events."""
        api = self.api
        modes = self.depart_lane_change_modes.items()
        ev = StepEvents()
        k = 0
        try:
            for k in range(n_steps):
                api.simulationStep()
                res = api.simulation.getSubscriptionResults()
                departed = res[_DEPARTED_IDS]
                if departed:
                    now = api.simulation.getTime()
                    for vid in departed:
                        api.vehicle.subscribe(vid, VEHICLE_VARS)
                        ev.depart_times[vid] = now
                        for prefix, mode in modes:
                            if vid.startswith(prefix):
                                api.vehicle.setLaneChangeMode(vid, mode)
                    ev.departed.extend(departed)
                arrived = res[_ARRIVED_IDS]
                if arrived:
                    now = api.simulation.getTime()
                    for vid in arrived:
                        ev.arrive_times[vid] = now
                    ev.arrived.extend(arrived)
                if res[_TELEPORT_START_IDS]:
                    ev.teleported.extend(res[_TELEPORT_START_IDS])
                if res[_COLLIDING_IDS]:
                    ev.colliding.update(res[_COLLIDING_IDS])
                    ev.collisions.extend(
                        ("junction" if c.type == "junction" else "lane", c.lane, c.colliderSpeed, c.victimSpeed)
                        for c in api.simulation.getCollisions()
                    )
        except Exception as exc:
            raise self._error(exc, k) from exc
        return ev

    def _error(self, exc: Exception, steps_done: int = 0) -> SumoError:
        """``SumoError`` naming the seed and the sim time (SUMO's own, or the last known one if SUMO is gone)."""
        try:
            now = self.api.simulation.getTime()
        except Exception:
            now = self._last_time + steps_done * self.options.step_length_s
        return SumoError(f"SUMO failed at sim time {now:.1f} s (seed {self.seed}): {exc}")

    def vehicles(self) -> dict:
        """``{vehicle_id: {VAR_*: value}}`` for every vehicle in the network."""
        return self.api.vehicle.getAllSubscriptionResults()

    def statistic(self, name: str) -> float:
        """A cumulative SUMO statistic, e.g. ``safety.emergencyBraking`` (as in --statistic-output)."""
        return float(self.api.simulation.getParameter("", f"stats.{name}"))

    # -- control -------------------------------------------------------------------------
    def _command(self, name: str, *args) -> None:
        """``api.vehicle.<name>(*args)``, a failure raised as :meth:`_error`'s ``SumoError``."""
        try:
            getattr(self.api.vehicle, name)(*args)
        except Exception as exc:
            raise self._error(exc) from exc

    def set_lane_change_mode(self, vehicle_id: str, mode: int) -> None:
        self._command("setLaneChangeMode", vehicle_id, mode)

    def slow_down(self, vehicle_id: str, speed_mps: float, duration_s: float) -> None:
        """Change the speed linearly to ``speed_mps`` over ``duration_s``, within SUMO's safe speed."""
        self._command("slowDown", vehicle_id, speed_mps, duration_s)

    def release_speed(self, vehicle_id: str) -> None:
        """Hand the speed back to SUMO's car-following model."""
        self._command("setSpeed", vehicle_id, -1)

    def request_lane_change(self, vehicle_id: str, direction: int, duration_s: float) -> None:
        """Ask SUMO's lane-change model to move ``direction`` lanes (+1 = left); it keeps safety gaps."""
        self._command("changeLaneRelative", vehicle_id, direction, duration_s)
