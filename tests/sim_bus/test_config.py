"""Bad robot.toml or URDF stops loading with a message naming the file and the key."""

from __future__ import annotations

import pytest

from standup.config.loader import ConfigError
from standup.sim_bus.config import load_robot_config


@pytest.mark.parametrize("pattern, replacement, key, reason", [
    (r"^normal_stiffness = .*$", "", "contact.normal_stiffness", "missing"),
    (r"^friction = .*$", "friction = 0.8\nfriction_coef = 0.9", "contact.friction_coef", "unknown key"),
    (r"^normal_damping = .*$", "normal_damping = -5.0", "contact.normal_damping", "out of range"),
    (r"^substeps = .*$", "substeps = 0", "physics.substeps", "out of range"),
    (r"^substeps = .*$", "substeps = 1.5", "physics.substeps", "integer"),
    (r"^enabled = .*$", "enabled = 1", "contact.enabled", "true or false"),
    (r"^counts_per_rev = .*$", "counts_per_rev = \"many\"", "sensors.encoder.counts_per_rev", "integer"),
    (r"^torque_limit = .*$", "", "torque_limit", "missing"),
    (r"^\[joints.knee\]$", "[joints.ankle]", "joints.ankle", "unknown key"),
    (r"^points = .*$", 'points = ["toe", "elbow"]', "contact.points", "'elbow' is not a frame"),
])
def test_bad_robot_toml_names_file_and_key(config_copy, pattern, replacement, key, reason):
    path = config_copy("robot.toml", pattern, replacement)
    with pytest.raises(ConfigError) as e:
        load_robot_config(path)
    assert e.value.key == key
    assert e.value.file == str(path)
    assert reason in str(e.value)
    assert str(path) in str(e.value) and key in str(e.value)


@pytest.mark.parametrize("pattern, replacement, key, reason", [
    (r'<mass value="3.5"/>', "", "link[link2]/inertial/mass@value", "missing"),
    (r'<mass value="3.5"/>', '<mass value="-3.5"/>', "link[link2]/inertial/mass@value", "out of range"),
    (r'<mass value="3.5"/>', '<mass value="heavy"/>', "link[link2]/inertial/mass@value", "expected a number"),
    (r'<axis xyz="0 -1 0"/>', '<axis xyz="1 0 0"/>', "joint[knee]/axis@xyz", "planar"),
    (r'<joint name="hip" type="revolute">', '<joint name="hip" type="prismatic">', "joint[hip]@type", "revolute"),
    (r'<link name="head"/>', "", "joint[head_joint]/child@link", "not a link"),
    (r'(?s)<joint name="head_joint".*?</joint>', "", "link[head]", "missing"),
])
def test_bad_urdf_names_file_and_key(config_copy, pattern, replacement, key, reason):
    config_copy("robot.urdf", pattern, replacement)
    path = config_copy.dir / "robot.toml"
    with pytest.raises(ConfigError) as e:
        load_robot_config(path)
    assert e.value.key == key, str(e.value)
    assert e.value.file.endswith("robot.urdf")
    assert reason in str(e.value)


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "robot.toml"
    bad.write_text("this is [not toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot_config(bad)
    with pytest.raises(ConfigError, match="file not found"):
        load_robot_config(tmp_path / "absent.toml")
