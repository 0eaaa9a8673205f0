"""The human drivers: the SUMO car-following model and parameters of the human-driven vehicle type.

Whether a merge loses capacity once a queue forms (the capacity drop: queue discharge 6-10 % below
the flow held before breakdown in the field) depends on how the humans follow and pull away, so
the humans' model is a config group (``drivers=<name>``, ``conf/drivers/<name>.yaml``) rather than
a constant. Only the human-driven type (``hdv``) reads it; the AVs keep their own type (``av``).
The default, ``krauss``, writes SUMO's Krauss defaults, exactly the type every earlier run drove.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from merge_rl.errors import ConfigError

#: SUMO's car-following models (the ``carFollowModel`` attribute of a vType)
CAR_FOLLOW_MODELS = (
    "Krauss",
    "KraussOrig1",
    "KraussPS",
    "KraussAB",
    "SmartSK",
    "Daniel1",
    "PWagner2009",
    "BKerner",
    "IDM",
    "IDMM",
    "EIDM",
    "Wiedemann",
    "W99",
    "ACC",
    "CACC",
)
#: vType attributes the scenario writes itself (the lane-change model is the one the env controls AVs with)
RESERVED = ("id", "carFollowModel", "laneChangeModel", "maxSpeed", "color", "vClass")
DEFAULT_TAU_S = 1.0  # SUMO's default desired time headway (tau) of every car-following model
HDV_COLOR = "200,200,200"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass
class DriversConfig:
    """The human drivers (``drivers=<name>``): a car-following model and its SUMO vType attributes.

    ``params`` are attributes of SUMO's ``<vType>`` (``accel``, ``decel``, ``tau``, ``sigma``,
    ``actionStepLength``, ``delta`` ...), written as given; one left out keeps SUMO's default.
    """

    name: str = "krauss"
    car_follow_model: str = "Krauss"
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, prefix: str = "drivers") -> None:
        if self.car_follow_model not in CAR_FOLLOW_MODELS:
            raise ConfigError(
                f"{prefix}.car_follow_model must be one of SUMO's {list(CAR_FOLLOW_MODELS)}, "
                f"got {self.car_follow_model!r}"
            )
        for key, value in self.params.items():
            where = f"{prefix}.params.{key}"
            if not isinstance(key, str) or not _NAME.match(key):
                raise ConfigError(f"{prefix}.params must be keyed by SUMO vType attribute names, got {key!r}")
            if key in RESERVED:
                raise ConfigError(f"{where} is set by the scenario, not by the drivers, got {value!r}")
            number = _number(value)
            if number is None or not math.isfinite(number):
                raise ConfigError(f"{where} must be a finite number, got {value!r}")
            if number < 0:
                raise ConfigError(f"{where} must be >= 0, got {value!r}")

    @property
    def tau_s(self) -> float:
        """The humans' desired time headway [s] (SUMO's ``tau``)."""
        return float(self.params.get("tau", DEFAULT_TAU_S))


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    try:
        return float(str(value))
    except ValueError:
        return None


def _xml(value: Any) -> str:
    """A value as written into the XML: ``1.7`` and ``"1.7"`` alike, an integer without ``.0``."""
    number = float(value)
    return f"{number:g}" if number == int(number) and abs(number) < 1e15 else repr(number)


def hdv_vtype_attributes(drivers: DriversConfig | None, speed_limit_mps: float) -> dict[str, str]:
    """The XML attributes of the human vType ``hdv``, in the order they are written."""
    drivers = drivers or DriversConfig()
    return {
        "id": "hdv",
        "carFollowModel": drivers.car_follow_model,
        "laneChangeModel": "LC2013",
        "maxSpeed": f"{speed_limit_mps}",
        **{k: _xml(v) for k, v in drivers.params.items()},
        "color": HDV_COLOR,
    }


def hdv_vtype_xml(drivers: DriversConfig | None, speed_limit_mps: float) -> str:
    """The ``<vType id="hdv" .../>`` element of the route file."""
    attrs = " ".join(f'{k}="{v}"' for k, v in hdv_vtype_attributes(drivers, speed_limit_mps).items())
    return f"<vType {attrs}/>"
