"""The rule registry: name -> how its TensorDict module is built and what it needs of the env.

Adding a rule is one module (or a few lines anywhere) and one :func:`register` call: a function
``build(params, env, seed)`` returning a TensorDict module that writes ``("agents","action")``
from the env's observation, where ``params`` are the evaluation's ``rules.*``
(:class:`~merge_rl.config.RuleConfig`), ``env`` its :class:`~merge_rl.config.EnvConfig` and
``seed`` the job's seed. ``env_overrides`` are env options the rule runs with (``lc2013`` hands
the AVs to SUMO's own model with ``env.control=lc2013``); ``action_sets`` the ones it can act in.
Registered rules are policies of ``python -m merge_rl.evaluate`` and ``merge_rl.replay``, in
registration order. It imports nothing of the project but its errors (the config reads it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from merge_rl.errors import ConfigError

BuildRule = Callable[..., object]  # (params, env, seed) -> TensorDictModule


@dataclass(frozen=True)
class Rule:
    name: str
    build: BuildRule
    env_overrides: tuple[str, ...] = ()
    action_sets: tuple[str, ...] = ("merge", "cooperative")


RULES: dict[str, Rule] = {}


def register(
    name: str,
    build: BuildRule,
    *,
    env_overrides: tuple[str, ...] = (),
    action_sets: tuple[str, ...] = ("merge", "cooperative"),
) -> Rule:
    """Register the rule ``name``; returns its entry (a name registered again is replaced)."""
    if not isinstance(name, str) or not name or name in ("trained", "trained_sampled"):
        raise ValueError(f"a rule needs a name of its own, got {name!r}")
    entry = RULES[name] = Rule(name, build, tuple(env_overrides), tuple(action_sets))
    return entry


def rule(name: str) -> Rule:
    try:
        return RULES[name]
    except KeyError:
        raise ConfigError(f"policies: {name!r} is not a registered rule ({list(RULES)})") from None


def make_rule_policy(name: str, params=None, *, env=None, seed: int = 0):
    """The rule ``name`` as a TensorDict module. ``params`` (the evaluation's ``rules.*``) and ``env``
    (its env config) are what the rule reads; rules without parameters or geometry take ``None``."""
    return rule(name).build(params, env, seed)
