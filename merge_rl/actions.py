"""The action sets as data: ``env.actions=<name>`` picks one of :data:`ACTION_SETS`.

Each action of a set is a lane intent (:data:`KEEP` / :data:`CHANGE`), a longitudinal intent
(:data:`CRUISE` / :data:`EASE_OFF`) and the rule that makes it legal in the env's ``action_mask``
(:data:`ALWAYS` / :data:`WHERE_LANE_CHANGE`: where a lane change is legal / :data:`WHERE_HOLD`). What the env does
with them (:mod:`merge_rl.envs.merge_env`): a change requests the lane change the road allows (the
merge from a merging lane; with a set whose ``move_over`` is on, also the move over from a
continuing lane beside one that merges), an ease off slows the AV down at
``env.ease_off_decel_mps2`` over the decision, and a :data:`HOLD` keeps the lane and makes the merge
illegal over the next ``env.hold_action_m`` metres (a commitment of several decisions in one: legal
on a merging lane where a merge is, while that distance ends at least ``env.stuck_distance_m``
before the merge point). Action :data:`IDLE` (0) of every set keeps the lane
and cruises, legal always: the only action of an empty slot.

The env, the rules, the probes and the analyses read the indices here; the models read the number
of actions from the env's specs. It imports nothing from the project: the config checks
``env.actions`` against :data:`ACTION_SETS` without importing the env.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

KEEP, CHANGE, HOLD = "keep", "change", "hold"  # lane intents (hold: keep, the merge illegal for a distance)
CRUISE, EASE_OFF = "cruise", "ease_off"  # longitudinal intents: SUMO's car following / slow down
ALWAYS, WHERE_LANE_CHANGE, WHERE_HOLD = "always", "where_lane_change", "where_hold"  # mask rules
IDLE = 0  # keep lane and cruise in every set: legal always, the only action of an empty slot


@dataclass(frozen=True)
class Action:
    """One action: its name, lane intent, longitudinal intent and mask rule."""

    name: str
    lane: str = KEEP
    longitudinal: str = CRUISE
    legal: str = ALWAYS

    def __post_init__(self) -> None:
        for field, value, allowed in (
            ("lane", self.lane, (KEEP, CHANGE, HOLD)),
            ("longitudinal", self.longitudinal, (CRUISE, EASE_OFF)),
            ("legal", self.legal, (ALWAYS, WHERE_LANE_CHANGE, WHERE_HOLD)),
        ):
            if value not in allowed:
                raise ValueError(f"action {self.name!r}: {field} must be one of {allowed}, got {value!r}")
        if (self.lane == HOLD) != (self.legal == WHERE_HOLD):
            raise ValueError(f"action {self.name!r}: a hold, and only a hold, is legal by the rule {WHERE_HOLD!r}")


def _per_action(field: str, value: str, doc: str) -> functools.cached_property:
    """An :class:`ActionSet` property: ``[n_actions]`` bool, indexed by the action, where the
    action's ``field`` is ``value`` (computed once per set: the env reads it every step)."""

    def flags(self: ActionSet) -> np.ndarray:
        return np.array([getattr(a, field) == value for a in self.actions])

    flags.__doc__ = f"``[n_actions]`` bool, indexed by the action: {doc}."
    return functools.cached_property(flags)


@dataclass(frozen=True)
class ActionSet:
    """A registered action set: its actions in index order and whether a lane change is also legal
    off merging lanes (``move_over``: away from a merging lane beside, where the road has a lane)."""

    name: str
    actions: tuple[Action, ...]
    move_over: bool = False

    def __post_init__(self) -> None:
        names = [a.name for a in self.actions]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"action set {self.name!r}: needs actions with distinct names, got {names}")
        first = self.actions[IDLE]
        if (first.lane, first.longitudinal, first.legal) != (KEEP, CRUISE, ALWAYS):
            raise ValueError(f"action set {self.name!r}: action {IDLE} must keep the lane and cruise, legal always")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def index(self, name: str) -> int:
        """The index of the action ``name``."""
        return self.names.index(name)

    changes_lane = _per_action("lane", CHANGE, "its lane intent is a change")
    holds = _per_action("lane", HOLD, "its lane intent is a hold")
    eases_off = _per_action("longitudinal", EASE_OFF, "its longitudinal intent is to ease off")
    always_legal = _per_action("legal", ALWAYS, "legal for every AV (mask rule :data:`ALWAYS`)")
    legal_with_lane_change = _per_action(
        "legal", WHERE_LANE_CHANGE, "legal where a lane change is (mask rule :data:`WHERE_LANE_CHANGE`)"
    )
    legal_with_hold = _per_action("legal", WHERE_HOLD, "legal where a hold is (mask rule :data:`WHERE_HOLD`)")

    @property
    def change_actions(self) -> tuple[int, ...]:
        """The indices whose lane intent is a change (P(lane change) is the sum of their probabilities)."""
        return tuple(int(i) for i in np.flatnonzero(self.changes_lane))

    @property
    def hold_actions(self) -> tuple[int, ...]:
        """The indices whose lane intent is a hold."""
        return tuple(int(i) for i in np.flatnonzero(self.holds))

    @property
    def ease_actions(self) -> tuple[int, ...]:
        """The indices whose longitudinal intent is to ease off."""
        return tuple(int(i) for i in np.flatnonzero(self.eases_off))

    @functools.cached_property
    def table(self) -> np.ndarray:
        """``[2, 2]`` int64: ``table[change, ease_off]`` is the index of the action with that lane and
        longitudinal intent (-1 where the set has none), for policies that decide the two intents
        (holds are not in it)."""
        out = np.full((2, 2), -1, np.int64)
        for i, a in enumerate(self.actions):
            if a.lane == HOLD:
                continue
            out[int(a.lane == CHANGE), int(a.longitudinal == EASE_OFF)] = i
        return out


ACTION_SETS: dict[str, ActionSet] = {}


def register_action_set(name: str, actions, *, move_over: bool = False) -> ActionSet:
    """Register the action set ``name`` (``env.actions=<name>``) of ``actions`` (:class:`Action`
    records in index order); returns its entry."""
    entry = ACTION_SETS[name] = ActionSet(name, tuple(actions), move_over)
    return entry


def action_set(name) -> ActionSet:
    """The registered set ``name`` (a string or the config's ``ActionSet`` enum)."""
    key = getattr(name, "value", name)
    if key not in ACTION_SETS:
        raise KeyError(f"env.actions={key!r} is not a registered action set ({sorted(ACTION_SETS)})")
    return ACTION_SETS[key]


# the paper's: keep lane / request a merge (only AVs on a merging lane have a choice)
register_action_set("merge", (Action("keep"), Action("merge", CHANGE, legal=WHERE_LANE_CHANGE)))
# lane intent x longitudinal intent: every AV has a choice; the change is also the move over
register_action_set(
    "cooperative",
    (
        Action("keep"),
        Action("merge", CHANGE, legal=WHERE_LANE_CHANGE),
        Action("keep_ease_off", KEEP, EASE_OFF),
        Action("merge_ease_off", CHANGE, EASE_OFF, WHERE_LANE_CHANGE),
    ),
    move_over=True,
)
# the cooperative set and a hold: zipper's move (stay in the ending lane for a stretch) as one decision
register_action_set(
    "cooperative_hold",
    (*ACTION_SETS["cooperative"].actions, Action("hold", HOLD, legal=WHERE_HOLD)),
    move_over=True,
)
