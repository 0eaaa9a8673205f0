"""The merge road and its demand: SUMO input files built from parameters."""
from merge_rl.scenario.demand import AV_PREFIX, DemandSpec, is_av, sample_departures, write_routes
from merge_rl.scenario.network import (
    APPROACH_EDGE,
    DOWNSTREAM_EDGE,
    RoadGeometry,
    SumoNotFoundError,
    build_network,
    sumo_binary,
)

__all__ = ["APPROACH_EDGE", "AV_PREFIX", "DOWNSTREAM_EDGE", "DemandSpec", "RoadGeometry", "SumoNotFoundError",
           "build_network", "is_av", "sample_departures", "sumo_binary", "write_routes"]
