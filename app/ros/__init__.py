"""The Fetch on ROS 1 through rosbridge (roslibpy): profile, connection, backend, scan; the robot-side nodes."""

from __future__ import annotations

from app.ros.profile import DEFAULT_PROFILE, RobotProfile, load_profile

__all__ = ["DEFAULT_PROFILE", "RobotProfile", "load_profile"]
