"""Agent slots: a vehicle keeps one padded slot from entering the controlled zone until it leaves.

Pure bookkeeping, no SUMO. Lifecycle of a slot: free -> taken by an arriving AV (lowest free
index, deterministic) -> done on the step its vehicle leaves -> free again only from the *next*
assignment on, so a leaving vehicle's final transition is never confused with a newcomer.
AVs that find no free slot are an overflow: counted and reported, never a crash.
"""

from __future__ import annotations

import heapq


class SlotTable:
    def __init__(self, max_agents: int) -> None:
        self.max_agents = max_agents
        self.reset()

    def reset(self) -> None:
        self.vehicle_of: list[str | None] = [None] * self.max_agents
        self.slot_of: dict[str, int] = {}
        self._free = list(range(self.max_agents))
        self._released: list[int] = []

    def release(self, slot: int) -> None:
        """The vehicle in ``slot`` left; the slot becomes free after the current step."""
        vid = self.vehicle_of[slot]
        if vid is not None:
            del self.slot_of[vid]
            self.vehicle_of[slot] = None
            self._released.append(slot)

    def end_step(self) -> None:
        """Slots released during this step become available to the next step's arrivals."""
        for s in self._released:
            heapq.heappush(self._free, s)
        self._released.clear()

    def assign(self, vehicle_id: str) -> int | None:
        """Give ``vehicle_id`` the lowest free slot; ``None`` if all are taken (overflow)."""
        if vehicle_id in self.slot_of:
            return self.slot_of[vehicle_id]
        if not self._free:
            return None
        s = heapq.heappop(self._free)
        self.vehicle_of[s] = vehicle_id
        self.slot_of[vehicle_id] = s
        return s

    def occupied(self) -> list[tuple[int, str]]:
        return [(s, v) for s, v in enumerate(self.vehicle_of) if v is not None]
