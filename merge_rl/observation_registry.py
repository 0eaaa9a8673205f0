"""The observation registry: name -> its view function, its sizes and the fewest neighbour slots it
needs (``env.observation=<name>``).

It sits below both of its users: the config checks a name and its neighbour slots here without
importing the env, and the env calls the view. The built-in views are named by their import path
and imported on first use; a user's is registered as a function
(:func:`merge_rl.envs.observation.register_observation` is this module's).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Union

#: the general observation's speed scale [m/s] (merge_rl.envs.observation.general_view)
GENERAL_SPEED_SCALE_MPS = 40.0
#: ... and its distance scale [m] (distances over it, clipped to 1)
GENERAL_DISTANCE_SCALE_M = 500.0
EGO_DIM = 3  # the paper's local view: speed, distance to the merge point, merged flag
NEIGHBOUR_DIM = 4  # per neighbour: dx, dv, dlane, is_av

#: ``("agents","ego")`` columns: speed / speed limit, distance to the merge point / approach length,
#: merged flag (1 on a lane that need not merge); with ``env.merge_broadcast_m`` > 0 the env appends
#: the merge area's mean speed / speed limit (column EGO_DIM)
EGO_SPEED, EGO_DISTANCE, EGO_MERGED = range(EGO_DIM)
EGO_BROADCAST = EGO_DIM
#: ``("agents","neighbours")`` features: dx (or the bumper gap) / range, (v_j - v_i) / speed limit,
#: lane_j - lane_i, is_av
NB_DX, NB_DV, NB_DLANE, NB_AV = range(NEIGHBOUR_DIM)
#: the neighbour rows of the leader / follower view, in order (``merge_rl.envs.observation.leader_follower_view``)
LEADER_FOLLOWER = ("own_leader", "own_follower", "adjacent_leader", "adjacent_follower")
ADJACENT_LEADER = LEADER_FOLLOWER.index("adjacent_leader")


@dataclass(frozen=True)
class Observation:
    """A registered observation: ``view(x, speed, lane, is_av, agents, params, with_gaps, *, merged,
    merge_s, adjacent) -> LocalView`` (the signature of ``merge_rl.envs.observation.local_view``),
    given as the function or as ``"module:function"``; its sizes, and the fewest neighbour slots it
    needs."""

    name: str
    view_ref: Union[Callable, str]
    ego_dim: int = EGO_DIM
    neighbour_dim: int = NEIGHBOUR_DIM
    min_neighbours: int = 1
    needs: str = ""  # why it needs min_neighbours, for the config's message
    # the env's per-vehicle road arrays it takes as keywords besides merged / merge_s / adjacent
    # (fields of the env's road read: stop_s, lanes_left, lanes_right, ...)
    road_keywords: tuple[str, ...] = ()
    # the speed its ego column EGO_SPEED is divided by [m/s]; None: the env's speed limit
    speed_scale_mps: float | None = None
    # the distance its ego column EGO_DISTANCE is divided by [m]; None: the road's approach length
    distance_scale_m: float | None = None

    @property
    def view(self) -> Callable:
        if callable(self.view_ref):
            return self.view_ref
        module, _, name = self.view_ref.partition(":")
        return getattr(importlib.import_module(module), name)


OBSERVATIONS: dict[str, Observation] = {}


def register_observation(
    name: str,
    view: Union[Callable, str],
    *,
    ego_dim: int = EGO_DIM,
    neighbour_dim: int = NEIGHBOUR_DIM,
    min_neighbours: int = 1,
    needs: str = "",
    road_keywords: tuple[str, ...] = (),
    speed_scale_mps: float | None = None,
    distance_scale_m: float | None = None,
) -> Observation:
    """Register the observation ``name`` (``env.observation=<name>``); returns its entry."""
    entry = OBSERVATIONS[name] = Observation(
        name,
        view,
        ego_dim,
        neighbour_dim,
        min_neighbours,
        needs,
        tuple(road_keywords),
        speed_scale_mps,
        distance_scale_m,
    )
    return entry


register_observation("local", "merge_rl.envs.observation:local_view")  # the paper's: the K nearest within range
register_observation(
    "leader_follower",
    "merge_rl.envs.observation:leader_follower_view",
    min_neighbours=4,
    needs="leader and follower in the own and the adjacent lane",
)
register_observation(
    "general",
    "merge_rl.envs.observation:general_view",
    ego_dim=EGO_DIM + 6,  # + merge_rl.envs.observation.GENERAL_EGO
    min_neighbours=4,
    needs="leader and follower in the own and the adjacent lane",
    road_keywords=("stop_s", "lanes_left", "lanes_right"),
    speed_scale_mps=GENERAL_SPEED_SCALE_MPS,
    distance_scale_m=GENERAL_DISTANCE_SCALE_M,
)
