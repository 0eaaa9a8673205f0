"""Bad input is refused before SUMO starts, with a one-line message naming the field."""

from __future__ import annotations

import subprocess
import sys

import pytest
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

import merge_rl
from merge_rl.composition import compose
from merge_rl.config import ConfigError
from merge_rl.scenario import network

BAD_RANGE = [
    ("env.max_agents=0", "env.max_agents"),
    ("env.max_agents=-1", "env.max_agents"),
    ("env.demand_levels_vph.high=-5", "env.demand_levels_vph.high"),
    ("env.reward.w_speed=inf", "env.reward.w_speed"),
    ("env.reward.w_merge=nan", "env.reward.w_merge"),
    ("env.neighbour_range_m=0", "env.neighbour_range_m"),
    ("env.neighbour_range_m=-3", "env.neighbour_range_m"),
    ("env.demand=extreme", "env.demand"),
    ("env.av_share=1.5", "env.av_share"),
    ("env.action_interval_s=0.7", "env.action_interval_s"),
    ("env.step_length_s=0", "env.step_length_s"),
]
BAD_COMPOSE = [
    ("env.backend=carla", "env.backend"),
    ("env.max_agentz=4", "max_agentz"),
    ("env.demand_levels_vph.high=abc", "env.demand_levels_vph.high"),
    ("env.max_agents=abc", "env.max_agents"),
    ("seed=abc", "seed"),
]


@pytest.mark.parametrize("override,field", BAD_RANGE)
def test_out_of_range_values_name_the_field(override, field):
    with pytest.raises(ConfigError) as info:
        merge_rl.make_env([override])
    msg = str(info.value)
    assert field in msg and "\n" not in msg


@pytest.mark.parametrize("override,field", BAD_COMPOSE)
def test_wrong_types_and_unknown_keys_fail_while_composing(override, field):
    with pytest.raises((HydraException, OmegaConfBaseException)) as info:
        compose([override])
    assert field in str(info.value)


def test_defaults_compose_and_presets_apply():
    cfg = compose()
    assert cfg.env.max_agents > 0 and cfg.env.backend.value == "libsumo" and cfg.seed == 0
    paper = compose(["scenario=paper"])
    assert paper.env.neighbour_range_m == 8.0 and paper.env.road_model.approach_length_m == 300.0
    assert paper.env.reward.collision_penalty == 0.0
    assert compose(["env.demand=high"]).env.flow_vph > compose(["env.demand=low"]).env.flow_vph


def test_missing_sumo_binary_gives_clear_message(monkeypatch, tmp_path):
    import sumo

    monkeypatch.setattr(sumo, "SUMO_HOME", str(tmp_path))
    monkeypatch.delenv("SUMO_HOME", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(network.SumoNotFoundError, match="pip install eclipse-sumo"):
        network.sumo_binary("sumo")


@pytest.mark.parametrize(
    "override,field",
    [
        ("env.max_agents=-1", "env.max_agents"),
        ("env.backend=carla", "env.backend"),
        ("env.max_agentz=4", "max_agentz"),
        ("seed=abc", "seed"),
    ],
)
def test_cli_refuses_bad_input_without_traceback(override, field):
    proc = subprocess.run(
        [sys.executable, "-m", "merge_rl.evaluate", override], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode != 0
    assert field in proc.stderr
    assert "Traceback" not in proc.stderr
