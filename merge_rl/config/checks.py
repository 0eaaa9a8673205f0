"""The field checks every config dataclass runs: each failure one :class:`ConfigError` naming the field
(``env.max_agents must be > 0, got -1``)."""

from __future__ import annotations

import math
from enum import Enum
from typing import Any

from merge_rl.errors import ConfigError


def check(ok: bool, name: str, msg: str, value: Any) -> None:
    """``ok``, or a :class:`ConfigError` "<name> <msg>, got <value>"."""
    if not ok:
        raise ConfigError(f"{name} {msg}, got {value!r}")


def finite(name: str, value: float) -> None:
    check(isinstance(value, (int, float)) and math.isfinite(value), name, "must be a finite number", value)


def positive(name: str, value: float) -> None:
    finite(name, value)
    check(value > 0, name, "must be > 0", value)


def one_of(name: str, value: Any, options: type[Enum]) -> None:
    """A closed set of options: an Enum member or its value (dataclasses built in Python)."""
    allowed = [o.value for o in options]
    check(getattr(value, "value", value) in allowed, name, f"must be one of {sorted(allowed)}", value)


def integer(name: str, value: Any, minimum: int = 1) -> None:
    """An integer >= ``minimum`` ("must be an integer > 0" for the default 1)."""
    bound = "> 0" if minimum == 1 else f">= {minimum}"
    check(isinstance(value, int) and value >= minimum, name, f"must be an integer {bound}", value)


def fraction(name: str, value: float) -> None:
    finite(name, value)
    check(0.0 <= value <= 1.0, name, "must be in [0, 1]", value)


# the names the config modules and the algorithms' configs import
_check, _finite, _positive, _one_of, _fraction = check, finite, positive, one_of, fraction
