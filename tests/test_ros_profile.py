"""The robot profile: the Fetch's defaults from assets/, overrides from a file, bad files refused in words."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.exceptions import InputError
from app.robot.kinematics import PLANNER_JOINTS
from app.ros.profile import DEFAULT_PROFILE, RobotProfile, load_profile


def test_default_profile_is_the_fetch_on_ros1():
    """The shipped TOML names the issue's topics and actions, and equals the dataclass defaults."""
    p = load_profile()
    assert DEFAULT_PROFILE.is_file()
    assert p == RobotProfile()
    assert p.arm_action == "arm_with_torso_controller/follow_joint_trajectory"
    assert p.arm_joints == PLANNER_JOINTS
    assert p.head_action == "head_controller/follow_joint_trajectory"
    assert (p.cmd_vel, p.odom, p.joint_states, p.robot_state) == ("/cmd_vel", "/odom", "/joint_states", "/robot_state")
    assert (p.lamp_command, p.lamp_state) == ("/uv_lamp/command", "/uv_lamp/state")
    assert p.head_camera == "/head_camera/depth_registered/points"
    assert p.rate_hz >= 10


def test_profile_file_overrides_some_keys(tmp_path: Path):
    """Keys given in a file replace the defaults; the rest stay; an int is accepted for a float."""
    f = tmp_path / "robot.toml"
    f.write_text('[base]\ncmd_vel = "/base_controller/command"\nrate_hz = 25\n[robot]\ncontroller_lag_s = 0.1\n')
    p = load_profile(f)
    assert p.cmd_vel == "/base_controller/command"
    assert p.rate_hz == pytest.approx(25.0)
    assert p.controller_lag_s == pytest.approx(0.1)
    assert p.odom == "/odom"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[base]\nspeed = 1\n", "unknown key 'base.speed'"),
        ('[base]\nrate_hz = "fast"\n', "must be a float"),
        ("[base]\nrate_hz = 5.0\n", "use ≥ 10 Hz"),
        ('[arm]\njoints = ["a", "b"]\n', "must name 8 joints"),
        ("[base\n", "not valid TOML"),
    ],
)
def test_bad_profiles_are_refused(tmp_path: Path, text: str, message: str):
    """Unknown keys, wrong types, a too slow /cmd_vel rate, a wrong joint count, broken TOML: InputError."""
    f = tmp_path / "robot.toml"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        load_profile(f)


def test_missing_profile_file():
    """A profile path that does not exist is named in the error."""
    with pytest.raises(InputError, match="does not exist"):
        load_profile("/nonexistent/robot.toml")
