"""A distribution of roads for one env (``env.mix``): each episode draws a road, a demand level and
an AV share, so that one policy meets many roads in training.

The draw is a pure function of the episode's route seed (:func:`draw`), so a worker's episodes, a
resumed run and a replay see the same roads. Demand is a factor of each road's measured capacity
(``capacity_vph``: what SUMO's drivers discharge from it, ``experiments/road_mix.py``), since
3,000 veh/h jams a one-lane merge and leaves a four-lane motorway empty. The variant is a whole
:class:`~merge_rl.config.EnvConfig` (road, speed limit, demand, AV share replaced), validated the
first time it is drawn; everything the specs depend on (slots, observation, actions) stays the env's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from merge_rl.config import EnvConfig, RoadConfig, RoadMixConfig
from merge_rl.scenario.generate import GENERATED, generate_road


@dataclasses.dataclass(frozen=True)
class Draw:
    """One episode's road (its index in ``env.mix.roads``), demand level and AV share."""

    road: int
    demand: str
    av_share: float


def draw(mix: RoadMixConfig, episode_seed: int) -> Draw:
    """The road, level and share of the episode whose route seed is ``episode_seed``."""
    rng = np.random.default_rng([int(episode_seed), 20_261_224])
    weights = np.array([float(dict(e).get("weight", 1.0)) for e in mix.roads])
    road = int(rng.choice(len(weights), p=weights / weights.sum()))
    demand = mix.demand[int(rng.integers(len(mix.demand)))]
    lo, hi = mix.av_share
    return Draw(road, demand, round(float(rng.uniform(lo, hi)), 3))


def road_entry(entry) -> tuple[RoadConfig, float | None, float]:
    """``(road, speed limit [m/s] or None for the env's, capacity [veh/h])`` of one ``env.mix.roads`` entry:
    a mapping with the RoadConfig's fields, ``capacity_vph`` and an optional ``weight`` (how often it is
    drawn, relative to the others; 1); a generated road's speed limit is its own."""
    fields = dict(entry)
    capacity = float(fields.pop("capacity_vph"))
    fields.pop("weight", None)
    road = RoadConfig(**fields)
    speed = generate_road(road.seed).speed_mps if road.preset == GENERATED and road.net_file is None else None
    return road, (road.speed_mps or speed), capacity


class RoadMix:
    """The variants of ``base.mix``, each road's validated once (building its network and reading it)."""

    def __init__(self, base: EnvConfig) -> None:
        self.base, self.mix = base, base.mix
        self._roads: dict[int, EnvConfig] = {}

    def variant(self, d: Draw) -> EnvConfig:
        """The env config of draw ``d``."""
        if d.road not in self._roads:
            road, speed, capacity = road_entry(self.mix.roads[d.road])
            cfg = dataclasses.replace(
                self.base,
                mix=RoadMixConfig(),
                road=road,
                speed_limit_mps=speed or self.base.speed_limit_mps,
                demand_levels_vph={k: f * capacity for k, f in self.mix.demand_factors.items()},
            )
            cfg.validate(f"env.mix.roads[{d.road}]")
            self._roads[d.road] = cfg
        return dataclasses.replace(self._roads[d.road], demand=d.demand, av_share=d.av_share)
