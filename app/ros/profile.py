"""The robot profile: every topic, action and limit of a robot on ROS, read from a TOML file (defaults: the Fetch)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import tomllib

from app.exceptions import InputError
from app.robot.kinematics import HEAD_JOINTS, PLANNER_JOINTS

DEFAULT_PROFILE = Path(__file__).resolve().parents[2] / "assets" / "robot_profiles" / "fetch_ros1.toml"
"""The Fetch on ROS 1 (arm_with_torso_controller, head_controller, /cmd_vel, /odom, the UV lamp node)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotProfile:
    """Names and limits of a robot on ROS; see assets/robot_profiles/fetch_ros1.toml for each field's meaning."""

    name: str = "Fetch (ROS 1)"
    controller_lag_s: float = 0.3
    """The arm controller's tracking lag [s] (feed-forward lead of every commanded pose)."""
    joint_state_timeout_s: float = 0.5
    """The run stops when no joint state arrives for this long [s]."""
    connect_timeout_s: float = 5.0
    """Wait for the connection and the first joint state [s]."""
    arm_action: str = "arm_with_torso_controller/follow_joint_trajectory"
    arm_joints: tuple[str, ...] = PLANNER_JOINTS
    """The robot's names of the planner's 8 joints, in PLANNER_JOINTS order."""
    arm_start_delay_s: float = 0.3
    """The goal's header.stamp is this far ahead of the robot's clock [s] (arm and base start together)."""
    head_action: str = "head_controller/follow_joint_trajectory"
    head_joints: tuple[str, ...] = HEAD_JOINTS
    scan_pans_rad: tuple[float, ...] = (-0.55, 0.0, 0.55)
    scan_tilt_rad: float = 0.75
    head_move_s: float = 1.5
    head_settle_s: float = 0.5
    cmd_vel: str = "/cmd_vel"
    odom: str = "/odom"
    rate_hz: float = 20.0
    """/cmd_vel and /uv_lamp/command rate while running [Hz]."""
    max_linear_m_per_s: float = 0.6
    max_angular_rad_per_s: float = 1.5
    position_tolerance_m: float = 0.02
    yaw_tolerance_rad: float = 0.03
    joint_states: str = "/joint_states"
    robot_state: str = "/robot_state"
    lamp_command: str = "/uv_lamp/command"
    lamp_state: str = "/uv_lamp/state"
    head_camera: str = "/head_camera/depth_registered/points"
    camera_transform: str = "fk"
    presence: str = "/uvbot/presence"
    """std_msgs/Bool: True while a person is in the treated area (a door contact, a PIR sensor, a person
    detector); "" turns the topic off."""
    laser_scan: str = "/base_scan"
    """sensor_msgs/LaserScan of the base laser, watched for new returns when laser_radius_m > 0."""
    laser_radius_m: float = 0.0
    """New laser returns within this range of the base hold the job [m]; 0 turns the laser watch off."""
    laser_margin_m: float = 0.15
    """A return is new when it is this much nearer than the same beam's return at the start of the watch [m]."""

    def __post_init__(self) -> None:
        """Validate the values a run depends on."""
        if len(self.arm_joints) != len(PLANNER_JOINTS):
            raise InputError(f"arm.joints must name {len(PLANNER_JOINTS)} joints; got {list(self.arm_joints)}")
        if len(self.head_joints) != 2:
            raise InputError(f"head.joints must name the pan and tilt joints; got {list(self.head_joints)}")
        if not self.rate_hz >= 10:
            raise InputError(f"base.rate_hz = {self.rate_hz}: the base stops 0.25 s after a /cmd_vel; use ≥ 10 Hz")
        for field in ("controller_lag_s", "arm_start_delay_s", "head_settle_s"):
            if not getattr(self, field) >= 0:
                raise InputError(f"{field} = {getattr(self, field)}; must be ≥ 0")
        for field in ("joint_state_timeout_s", "connect_timeout_s", "head_move_s", "max_linear_m_per_s",
                      "max_angular_rad_per_s", "position_tolerance_m", "yaw_tolerance_rad"):  # fmt: skip
            if not getattr(self, field) > 0:
                raise InputError(f"{field} = {getattr(self, field)}; must be > 0")
        if not self.scan_pans_rad:
            raise InputError("head.scan_pans_rad must hold at least one pan angle")
        if not self.laser_radius_m >= 0 or not self.laser_margin_m > 0:
            raise InputError(
                f"safety.laser_radius_m = {self.laser_radius_m} must be ≥ 0 (0: off) and safety.laser_margin_m ="
                f" {self.laser_margin_m} > 0"
            )
        if self.camera_transform != "fk":
            raise InputError(f"camera.transform = {self.camera_transform!r}; only 'fk' (our URDF) is supported")


_KEYS: dict[tuple[str, str], str] = {
    ("robot", "name"): "name",
    ("robot", "controller_lag_s"): "controller_lag_s",
    ("robot", "joint_state_timeout_s"): "joint_state_timeout_s",
    ("robot", "connect_timeout_s"): "connect_timeout_s",
    ("arm", "action"): "arm_action",
    ("arm", "joints"): "arm_joints",
    ("arm", "start_delay_s"): "arm_start_delay_s",
    ("head", "action"): "head_action",
    ("head", "joints"): "head_joints",
    ("head", "scan_pans_rad"): "scan_pans_rad",
    ("head", "scan_tilt_rad"): "scan_tilt_rad",
    ("head", "move_s"): "head_move_s",
    ("head", "settle_s"): "head_settle_s",
    ("base", "cmd_vel"): "cmd_vel",
    ("base", "odom"): "odom",
    ("base", "rate_hz"): "rate_hz",
    ("base", "max_linear_m_per_s"): "max_linear_m_per_s",
    ("base", "max_angular_rad_per_s"): "max_angular_rad_per_s",
    ("base", "position_tolerance_m"): "position_tolerance_m",
    ("base", "yaw_tolerance_rad"): "yaw_tolerance_rad",
    ("topics", "joint_states"): "joint_states",
    ("topics", "robot_state"): "robot_state",
    ("topics", "lamp_command"): "lamp_command",
    ("topics", "lamp_state"): "lamp_state",
    ("topics", "head_camera"): "head_camera",
    ("camera", "transform"): "camera_transform",
    ("safety", "presence"): "presence",
    ("safety", "laser_scan"): "laser_scan",
    ("safety", "laser_radius_m"): "laser_radius_m",
    ("safety", "laser_margin_m"): "laser_margin_m",
}


def load_profile(path: Path | str | None = None) -> RobotProfile:
    """Read a robot profile (None: the Fetch's default); unknown keys are errors, missing keys keep the defaults.

    Raises:
        InputError: the file is missing, not TOML, or holds an unknown key or a bad value.
    """
    p = DEFAULT_PROFILE if path is None else Path(path)
    if not p.is_file():
        raise InputError(f"robot profile '{p}' does not exist")
    try:
        data: dict[str, Any] = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"robot profile '{p}' is not valid TOML: {exc}") from None
    fields = {f.name: f for f in dataclasses.fields(RobotProfile)}
    values: dict[str, Any] = {}
    for section, table in data.items():
        if not isinstance(table, dict):
            raise InputError(f"robot profile '{p}': '{section}' must be a [table]")
        for key, value in table.items():
            name = _KEYS.get((section, key))
            if name is None:
                known = sorted(f"{s}.{k}" for s, k in _KEYS)
                raise InputError(f"robot profile '{p}': unknown key '{section}.{key}'; known keys: {known}")
            default = fields[name].default
            v = value
            if isinstance(default, tuple):
                v = tuple(value) if isinstance(value, list) else value
            elif isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
                v = float(value)
            if type(v) is not type(default):
                kind = type(default).__name__
                raise InputError(f"robot profile '{p}': '{section}.{key}' = {value!r} must be a {kind}")
            values[name] = v
    return RobotProfile(**values)
