"""The memory bound of POCA's counterfactual sets: a batch of many slots that cannot fit is refused
in one line naming the field and the largest value that fits."""

import re

import pytest

from merge_rl import limits
from merge_rl.composition import compose
from merge_rl.errors import ConfigError

GiB = 1024**3
MOTORWAY_M = "24500112,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge"
MOTORWAY_RAMP = "119257908,119257909,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge,24500114"
MOTORWAY_256 = [
    "road.net_file=docs/examples/motorway/motorway.net.xml",
    "road.route_shares=[0.7,0.1,0.1,0.1]",
    f"road.routes=[[{MOTORWAY_M},24500114],[{MOTORWAY_M},4711000],[119257906,{MOTORWAY_RAMP}],"
    f"[119257907,{MOTORWAY_RAMP}]]",
    "env.av_share=1.0",
    "env.max_agents=256",
]


def test_counterfactual_pairs_grow_with_the_square_of_the_slots():
    assert limits.counterfactual_bytes(64, 256, 256) == 4 * limits.counterfactual_bytes(64, 256, 128)
    # 256 steps x 256^2 pairs x 1,536 B: 24 GiB at 256 slots, 6 GiB at 128
    assert limits.counterfactual_bytes(64, 256, 256) == 256 * 256**2 * 1536


def test_256_slots_on_8_gib_are_refused_naming_the_minibatch_and_what_fits(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 8 * GiB)
    with pytest.raises(ConfigError) as info:
        compose(MOTORWAY_256)
    msg = str(info.value)
    assert "\n" not in msg and msg.endswith(", got 256"), msg
    most = int(
        re.match(
            r"algo\.minibatch_size is too large for this machine's 8\.0 GiB \(algo\.minibatch_size <= (\d+) fits\)", msg
        ).group(1)
    )
    assert "POCA's counterfactual sets 24.0 GiB (env.max_agents^2 pairs per step)" in msg
    # the value it names fits, one more does not
    cfg = compose([*MOTORWAY_256, f"algo.minibatch_size={most}"])
    assert cfg.algo.minibatch_size == most
    with pytest.raises(ConfigError, match=r"^algo\.minibatch_size is too large"):
        compose([*MOTORWAY_256, f"algo.minibatch_size={most + 1}"])


def test_128_slots_fit_on_8_gib_as_measured(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 8 * GiB)  # measured: 5.9 GiB peak
    assert compose([*MOTORWAY_256, "env.max_agents=128"]).algo.minibatch_size == 256


def test_the_pairs_bound_is_poca_only(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 8 * GiB)
    assert compose([*MOTORWAY_256, "algo=mappo"]).env.max_agents == 256
