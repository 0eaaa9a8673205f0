"""How the capacity measurement splits its inflow (``experiments/bottleneck_capacity.py``), which
``benchmarks/headroom.py``'s cells take over so that a cell's demand is the one its capacity was
measured under."""

from __future__ import annotations

CASES = {  # name -> share of the demand entering on the ending lane
    "merge": 0.5,  # both lanes feed the merge: the bottleneck capacity (ROAD_MERGING_SHARE where the road has one)
    "continuing_lane_only": 0.0,  # contrast: one inserting lane, no merge (the insertion limit)
}
# the share of a route's inflow on its merging lanes where the road's own differs from the lane drop's
# half: the bottleneck's three merging entry lanes and one continuing lane take the inflow evenly, as
# its preset says (conf/road/bottleneck.yaml) and as Flow feeds it
ROAD_MERGING_SHARE = {"bottleneck": 0.75}


def merging_share(road: str, case: str = "merge") -> float:
    """The share of the inflow on the merging lanes in ``case`` on preset ``road``."""
    return ROAD_MERGING_SHARE.get(road, CASES[case]) if case == "merge" else CASES[case]
