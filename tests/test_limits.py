"""The memory bound of POCA's counterfactual sets: a batch of many slots that cannot fit is refused
in one line naming the field and the largest value that fits."""

import json
import re
from pathlib import Path

import pytest

from merge_rl import limits
from merge_rl.composition import compose
from merge_rl.errors import ConfigError

GiB = 1024**3
ROOT = Path(__file__).resolve().parents[1]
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
    # 256 steps x 256^2 pairs x 115 B: 1.8 GiB at 256 slots; recomputed in the backward, 32 B
    assert limits.counterfactual_bytes(64, 256, 256) == 256 * 256**2 * 115
    assert limits.counterfactual_bytes(64, 256, 256, checkpointed=True) == 256 * 256**2 * 32
    assert limits.counterfactual_bytes(128, 256, 256) == 2 * limits.counterfactual_bytes(64, 256, 256)


def update_estimate(cfg) -> int:
    """The bound's bytes of one update process: the batch, the model, a minibatch, the process."""
    a, env, m = cfg.algo, cfg.env, cfg.model
    return (
        limits.BATCH_COPIES * cfg.collector.frames_per_batch * limits.frame_bytes(env.max_agents, env.max_neighbours)
        + limits.model_bytes(m.hidden)
        + limits.agent_bytes(m.hidden, a.minibatch_size, env.max_agents, env.max_neighbours)
        + limits.counterfactual_bytes(m.hidden, a.minibatch_size, env.max_agents, a.checkpoint_counterfactual)
        + limits.WORKER_BYTES
    )


@pytest.mark.parametrize(
    "name, variant",
    [
        ("scale_agents_memory.json", "slots_256"),
        ("scale_agents_memory_checkpoint.json", "slots_256"),
        ("scale_agents_memory_128.json", "slots_128"),
    ],
)
def test_the_estimate_is_within_10_percent_of_the_measured_peaks(name, variant):
    """``benchmarks/scale_agents.py``'s update processes (the motorway, 252.7 and 120.6 active agents
    at 256 and 128 slots): the bound's estimate of one against its peak resident set."""
    results = json.loads((ROOT / "benchmarks" / "results" / name).read_text())
    row = results["variants"][variant]
    cfg = compose([*row["overrides"], *results["args"]["overrides"]])
    assert cfg.algo.minibatch_size == row["update"]["minibatch_size"] == 256 and row["update"]["fits"]
    measured = row["update"]["rss_peak_bytes"]
    assert abs(update_estimate(cfg) / measured - 1) < 0.10, (update_estimate(cfg) / GiB, measured / GiB)


def test_256_slots_fit_on_8_gib_and_are_refused_on_6_naming_the_minibatch_and_what_fits(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 8 * GiB)
    assert compose(MOTORWAY_256).algo.minibatch_size == 256  # measured: the update peaked at 5.35 GiB
    monkeypatch.setattr(limits, "machine_memory", lambda: 6 * GiB)
    with pytest.raises(ConfigError) as info:
        compose(MOTORWAY_256)
    msg = str(info.value)
    assert "\n" not in msg and msg.endswith(", got 256"), msg
    most = int(
        re.match(
            r"algo\.minibatch_size is too large for this machine's 6\.0 GiB \(algo\.minibatch_size <= (\d+) fits, "
            r"or algo\.checkpoint_counterfactual=true at this size\)",
            msg,
        ).group(1)
    )
    assert "POCA's counterfactual sets 1.8 GiB (env.max_agents^2 pairs per step)" in msg
    # the value it names fits, one more does not; the other way it names fits too
    assert compose([*MOTORWAY_256, f"algo.minibatch_size={most}"]).algo.minibatch_size == most
    with pytest.raises(ConfigError, match=r"^algo\.minibatch_size is too large"):
        compose([*MOTORWAY_256, f"algo.minibatch_size={most + 1}"])
    assert compose([*MOTORWAY_256, "algo.checkpoint_counterfactual=true"]).algo.checkpoint_counterfactual


def test_128_slots_fit_on_4_gib_as_measured(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 4 * GiB)  # measured: 2.48 GiB peak + 2 workers
    assert compose([*MOTORWAY_256, "env.max_agents=128"]).algo.minibatch_size == 256


def test_the_pairs_bound_is_poca_only(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 8 * GiB)
    assert compose([*MOTORWAY_256, "algo=mappo"]).env.max_agents == 256
