"""The human drivers group: the default writes the human vType every earlier run drove, a preset's
model and parameters reach SUMO, a bad one is refused in one line."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import libsumo
import pytest

from merge_rl.composition import compose
from merge_rl.config import CONF_DIR, ConfigError, EnvConfig
from merge_rl.scenario import DemandSpec, sumo_binary, write_routes
from merge_rl.scenario.drivers import DriversConfig

# the human vType of the route files before drivers were a group (merge_rl/scenario/demand.py)
TODAYS_HDV = '  <vType id="hdv" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="25.0" color="200,200,200"/>'
TODAYS_AV = '  <vType id="av" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="25.0" color="255,40,40"/>'
SPEC = DemandSpec(flow_vph=1800.0, merging_lane_share=0.5, av_share=0.3, horizon_s=60.0)


def _vtypes(path) -> dict[str, dict[str, str]]:
    return {t.get("id"): t.attrib for t in ET.parse(path).getroot().findall("vType")}


def test_default_drivers_write_todays_vtype_lines(tmp_path):
    road = EnvConfig().road_model
    for drivers in (None, DriversConfig(), compose([]).env.drivers):
        lines = write_routes(SPEC, 3, tmp_path / "r.rou.xml", road, drivers).read_text().splitlines()
        assert lines[1] == TODAYS_HDV and lines[2] == TODAYS_AV


def test_every_preset_is_a_valid_drivers_config():
    names = sorted(p.stem for p in (CONF_DIR / "drivers").glob("*.yaml"))
    assert "krauss" in names and len(names) >= 2
    for name in names:
        assert compose([f"drivers={name}"]).env.drivers.name == name


def test_calibrated_preset_reaches_the_routes_file_and_sumo(tmp_path):
    cfg = compose(["drivers=krauss_calibrated"])
    assert cfg.drivers is cfg.env.drivers and cfg.env.drivers.params == {"accel": 2.2}
    drivers = DriversConfig(
        name="idm", car_follow_model="IDM", params={**cfg.env.drivers.params, "tau": 1.2, "delta": 3}
    )
    for case in (cfg.env.drivers, drivers):
        path = write_routes(SPEC, 3, tmp_path / f"{case.name}.rou.xml", cfg.env.road_model, case)
        hdv = _vtypes(path)["hdv"]
        assert hdv["carFollowModel"] == case.car_follow_model and hdv["laneChangeModel"] == "LC2013"
        assert {k: float(hdv[k]) for k in case.params} == case.params
        assert _vtypes(path)["av"] == ET.fromstring(TODAYS_AV.strip()).attrib  # the AVs keep their own type
    libsumo.start([sumo_binary(), "-n", cfg.env.road_model.net_file, "-r", str(path), "--no-step-log", "true"])
    try:
        libsumo.simulationStep(5.0)
        assert libsumo.vehicletype.getAccel("hdv") == pytest.approx(2.2)
        assert libsumo.vehicletype.getTau("hdv") == pytest.approx(1.2)
        assert libsumo.vehicletype.getAccel("av") == pytest.approx(2.6)  # SUMO's default
        assert libsumo.vehicletype.getTau("av") == pytest.approx(1.0)
    finally:
        libsumo.close()


@pytest.mark.parametrize(
    "drivers, field",
    [
        (dict(car_follow_model="Kraus"), "drivers.car_follow_model"),
        (dict(params={"accel": -1.0}), "drivers.params.accel"),
        (dict(params={"tau": "fast"}), "drivers.params.tau"),
        (dict(params={"sigma": float("nan")}), "drivers.params.sigma"),
        (dict(params={"maxSpeed": 30.0}), "drivers.params.maxSpeed"),
        (dict(params={"bad name": 1.0}), "drivers.params"),
    ],
)
def test_bad_drivers_are_refused_in_one_line(drivers, field):
    with pytest.raises(ConfigError) as info:
        DriversConfig(**drivers)
    assert str(info.value).startswith(field) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "override, field",
    [("drivers.params.accel=-2", "drivers.params.accel"), ("drivers.car_follow_model=Foo", "drivers.car_follow_model")],
)
def test_bad_drivers_overrides_are_refused_when_composing(override, field):
    with pytest.raises(ConfigError) as info:
        compose(["drivers=krauss_calibrated", override])
    assert str(info.value).startswith(field) and "\n" not in str(info.value)


def test_overrides_set_and_add_vtype_attributes():
    cfg = compose(["drivers=krauss_calibrated", "drivers.params.accel=2.0", "+drivers.params.tau=1.2"])
    assert cfg.env.drivers.params == {"accel": 2.0, "tau": 1.2} and cfg.env.drivers_config.tau_s == 1.2


def test_the_evaluation_composes_the_drivers_group():
    cfg = compose(["drivers=krauss_calibrated", "policies=[keep_lane]"], config_name="evaluate")
    assert cfg.drivers is cfg.env.drivers and cfg.env.drivers.name == "krauss_calibrated"


def test_a_shorter_human_headway_bounds_the_sumo_step():
    EnvConfig(drivers=DriversConfig(params={"tau": 0.5}))  # 0.25 s steps: fine
    with pytest.raises(ConfigError, match=r"^env.step_length_s must be <= the drivers' reaction time tau = 0.2 s"):
        EnvConfig(drivers={"params": {"tau": 0.2}})


def test_a_checkpoint_without_drivers_loads_as_krauss():
    from merge_rl.config import PRETRAINED
    from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint, stored_config

    path = resolve_checkpoint(PRETRAINED["merge"])
    assert "drivers" not in stored_config(path) and "drivers" not in stored_config(path)["env"]
    cfg = checkpoint_config(path)
    assert cfg.drivers == cfg.env.drivers == DriversConfig()


def test_the_env_drives_its_humans_with_the_drivers_group():
    import libsumo

    from merge_rl import make_env

    env = make_env(["drivers=krauss_calibrated", "env.episode_s=30"])
    try:
        env.set_seed(3)
        env.reset()
        assert libsumo.vehicletype.getAccel("hdv") == pytest.approx(2.2)
        assert libsumo.vehicletype.getAccel("av") == pytest.approx(2.6)  # AVs keep their own type
    finally:
        env.close()
