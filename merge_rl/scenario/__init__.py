"""The merge road and its demand: a road read from any SUMO network, SUMO input files built from parameters."""

from merge_rl.scenario.demand import AV_PREFIX, DemandSpec, is_av, sample_departures, write_routes
from merge_rl.scenario.network import PRESET_ROUTES, SumoNotFoundError, preset_network, sumo_binary
from merge_rl.scenario.road import Lane, Road, RoadError, build_road

__all__ = [
    "AV_PREFIX",
    "DemandSpec",
    "Lane",
    "PRESET_ROUTES",
    "Road",
    "RoadError",
    "SumoNotFoundError",
    "build_road",
    "is_av",
    "preset_network",
    "sample_departures",
    "sumo_binary",
    "write_routes",
]
