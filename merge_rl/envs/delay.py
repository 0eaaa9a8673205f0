"""Delay of every vehicle due so far: SUMO's time loss on the road plus the insertion delay.

A vehicle is *due* once its scheduled departure time has passed. Its delay at time ``t`` is

* waiting for insertion: ``t - t_scheduled`` (a jammed entry counts; holding the inflow back
  cannot pay, which is how average-speed rewards are gamed);
* on the road: ``(t_inserted - t_scheduled) + timeLoss`` (SUMO's own time loss so far);
* arrived: the same with the time loss at its last reading before it left.

:class:`DelayLedger` keeps these per vehicle from the env's per-step reads (no SUMO here); its
``total`` over all due vehicles, differenced per step, is the cooperative scenario's team delay,
and ``total / due`` at the horizon is the evaluation's ``mean_delay_s``. For an arrived vehicle the
last reading is at most one decision step old, so the ledger's delay can fall short of SUMO's
tripinfo ``timeLoss + departDelay`` by the loss of that last interval.
"""

from __future__ import annotations

import bisect
import xml.etree.ElementTree as ET
from pathlib import Path


def scheduled_departures(route_file: str | Path) -> dict[str, float]:
    """``{vehicle id: scheduled depart time [s]}`` of a route file's ``<vehicle>`` elements."""
    out = {}
    for el in ET.parse(route_file).getroot().iter("vehicle"):
        depart = el.get("depart", "0")
        try:
            out[el.get("id")] = float(depart)
        except ValueError:  # "triggered", "now", ...: no schedule to be late for
            continue
    return out


class DelayLedger:
    """Per-vehicle delay bookkeeping for one episode (see the module docstring)."""

    def __init__(self, schedule: dict[str, float]) -> None:
        self.schedule = schedule
        order = sorted(schedule.items(), key=lambda kv: kv[1])
        self._times = [t for _, t in order]
        self._ids = [v for v, _ in order]
        self._n_due = 0  # vehicles due at the last ``advance``
        self._waiting: set[str] = set()  # due, not inserted
        self._waiting_sched = 0.0  # summed scheduled times of the waiting vehicles
        self.inserted: dict[str, float] = {}  # id -> insertion delay [s]
        self.time_loss: dict[str, float] = {}  # id -> SUMO's time loss at its latest reading [s]
        self._fixed = 0.0  # insertion delay + time loss of every inserted vehicle (kept up to date)
        self._last_total = 0.0

    def advance(self, t: float) -> None:
        """Vehicles scheduled up to ``t`` become due (call before :meth:`insert` of the same step)."""
        n = bisect.bisect_right(self._times, t + 1e-9)
        for v in self._ids[self._n_due : n]:
            if v not in self.inserted:
                self._waiting.add(v)
                self._waiting_sched += self.schedule[v]
        self._n_due = n

    def insert(self, vehicle_id: str, t: float) -> None:
        """``vehicle_id`` was inserted at ``t``."""
        if vehicle_id in self.schedule and vehicle_id not in self.inserted:
            late = max(0.0, t - self.schedule[vehicle_id])
            self.inserted[vehicle_id] = late
            self._fixed += late
            if vehicle_id in self._waiting:
                self._waiting.discard(vehicle_id)
                self._waiting_sched -= self.schedule[vehicle_id]

    def read_time_loss(self, vehicle_id: str, loss: float) -> None:
        """SUMO's current time loss of an inserted vehicle."""
        if vehicle_id in self.inserted:
            self._fixed += loss - self.time_loss.get(vehicle_id, 0.0)
            self.time_loss[vehicle_id] = loss

    @property
    def due(self) -> int:
        """Vehicles whose scheduled departure had passed at the last :meth:`advance`."""
        return self._n_due

    @property
    def waiting(self) -> int:
        """Due vehicles not inserted yet."""
        return len(self._waiting)

    @property
    def waiting_ids(self) -> set[str]:
        """The due vehicles not inserted yet (read only)."""
        return self._waiting

    def total(self, t: float) -> float:
        """Summed delay of every vehicle due at the last :meth:`advance` (to ``t``) [s]."""
        return self._fixed + len(self._waiting) * t - self._waiting_sched

    def step(self, t: float) -> float:
        """Delay accrued since the previous ``step`` (the first: since time 0) [s]."""
        total = self.total(t)
        delta, self._last_total = total - self._last_total, total
        return delta

    def per_vehicle(self, t: float) -> dict[str, float]:
        """``{id: delay at t}`` of every due vehicle."""
        out = {v: t - self.schedule[v] for v in self._waiting}
        out.update({v: late + self.time_loss.get(v, 0.0) for v, late in self.inserted.items()})
        return out
