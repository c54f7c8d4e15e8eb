"""config/robot.yaml: values from PROCAN.md, and bad input named clearly."""
import numpy as np
import pytest
import yaml

from procan_ros.resources import config_path
from procan_ros.robot_config import ConfigError, load_robot_config


def test_shipped_config_matches_the_study():
    cfg = load_robot_config()
    assert cfg.base_mass("light") == pytest.approx(1.874)
    assert cfg.base_mass("heavy") == pytest.approx(10.5)
    assert cfg.base_mass(3.2) == pytest.approx(3.2)
    np.testing.assert_allclose(cfg.velocity_limit, [0.581, 0.581, 0.769, 0.769, 13.08, 13.08])
    np.testing.assert_allclose(cfg.effort_limit, [4.52, 4.52, 3.43, 3.43, 0.216, 0.216])
    arm = sum(v["mass_kg"] for v in cfg.links.values())
    assert arm == pytest.approx(1.281)
    assert [r.a_prev for r in cfg.dh] == [0.116, 0.0, 0.23, 0.1721, 0.0205, -0.0019, 0.0884]
    assert cfg.pose("stowed").shape == (6,)
    assert cfg.pose("extended").shape == (6,)


@pytest.mark.parametrize("bad", ["light-ish", 0.0, -1.0, float("nan"), "nan", None])
def test_bad_base_mass_is_named(bad):
    cfg = load_robot_config()
    with pytest.raises(ConfigError, match="base mass|base_mass"):
        cfg.base_mass(bad)


def _write(tmp_path, mutate):
    raw = yaml.safe_load(config_path("robot.yaml").read_text())
    mutate(raw)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_malformed_yaml_fails_with_its_path(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("dh: [\n  - {name: j1")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_robot_config(path)


@pytest.mark.parametrize("mutate, key", [
    (lambda r: r["base"]["mass_presets_kg"].update(light=-2.0), "base.mass_presets_kg.light"),
    (lambda r: r.__setitem__("velocity_limit_rad_s", [1, 2, 3]), "velocity_limit_rad_s"),
    (lambda r: r["poses"].__setitem__("stowed", [0, 0, 0, 0, 0, float("nan")]), "poses.stowed"),
    (lambda r: r["links"]["link3"].__setitem__("mass_kg", "heavy"), "links.link3.mass_kg"),
    (lambda r: r["dh"][2].__setitem__("a_prev", "x"), r"dh\[2\].a_prev"),
    (lambda r: r.pop("cubesat"), "cubesat"),
])
def test_invalid_values_name_the_parameter(tmp_path, mutate, key):
    with pytest.raises(ConfigError, match=key):
        load_robot_config(_write(tmp_path, mutate))
