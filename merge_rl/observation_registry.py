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
) -> Observation:
    """Register the observation ``name`` (``env.observation=<name>``); returns its entry."""
    entry = OBSERVATIONS[name] = Observation(name, view, ego_dim, neighbour_dim, min_neighbours, needs)
    return entry


register_observation("local", "merge_rl.envs.observation:local_view")  # the paper's: the K nearest within range
register_observation(
    "leader_follower",
    "merge_rl.envs.observation:leader_follower_view",
    min_neighbours=4,
    needs="leader and follower in the own and the adjacent lane",
)
