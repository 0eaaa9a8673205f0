"""The action sets as data (merge_rl.actions): the built-in sets hold the actions the env and the
rules used as index arithmetic before (a change: odd index; an ease off: index >= 2), the config's
enum names registered sets only, and a malformed set is refused when registered."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from merge_rl import actions
from merge_rl.config import ActionSet, ConfigError, EnvConfig
from merge_rl.policies.rules import BOTH_SETS, COOPERATIVE, act


def test_the_built_in_sets_are_the_index_arithmetic_they_replace():
    for name, n in (("merge", 2), ("cooperative", 4)):
        s = actions.ACTION_SETS[name]
        idx = np.arange(n)
        assert s.n_actions == n and s.names[:2] == ("keep", "merge")
        assert (s.changes_lane == (idx % 2 == 1)).all() and (s.eases_off == (idx >= 2)).all()
        assert (s.legal_with_lane_change == s.changes_lane).all() and (s.always_legal == ~s.changes_lane).all()
    coop = actions.ACTION_SETS["cooperative"]
    assert coop.change_actions == (1, 3) and coop.ease_actions == (2, 3) and coop.move_over
    assert not actions.ACTION_SETS["merge"].move_over
    change, ease = torch.tensor([False, True, False, True]), torch.tensor([False, False, True, True])
    assert act(COOPERATIVE, change, ease).tolist() == [0, 1, 2, 3]
    assert act(BOTH_SETS, change).tolist() == [0, 1, 0, 1] and act(BOTH_SETS, change).dtype == torch.int64


def test_the_configs_enum_names_the_registry_and_the_config_checks_it():
    assert {a.value for a in ActionSet} <= set(actions.ACTION_SETS)
    with pytest.raises(ConfigError, match="env.actions"):
        EnvConfig(actions="nope")


def test_a_malformed_set_is_refused():
    with pytest.raises(ValueError, match="action 0"):
        actions.ActionSet("bad", (actions.Action("ease_off", longitudinal=actions.EASE_OFF),))
    with pytest.raises(ValueError, match="distinct"):
        actions.ActionSet("bad", (actions.Action("keep"), actions.Action("keep")))
    with pytest.raises(ValueError, match="lane"):
        actions.Action("sideways", lane="jump")
