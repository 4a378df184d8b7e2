"""The robot's timing in one import: the trajectory type, lamp-path timing and lamp-off transfers.

The code lives in :mod:`app.robot.trajectory`, :mod:`app.robot.lamp_timing` and :mod:`app.robot.transfers`;
importing this module loads TOPP-RA and ruckig (what ``warm_up`` wants).
"""

from __future__ import annotations

from app.robot.lamp_timing import SpeedChange, TimedPath, densify, fillet_corners, time_lamp_path, to_base
from app.robot.trajectory import ACCELERATION_LIMITS, JointTrajectory, TimingParams, hold, lead
from app.robot.transfers import base_drive, transfer

__all__ = [
    "ACCELERATION_LIMITS",
    "JointTrajectory",
    "SpeedChange",
    "TimedPath",
    "TimingParams",
    "base_drive",
    "densify",
    "fillet_corners",
    "hold",
    "lead",
    "time_lamp_path",
    "to_base",
    "transfer",
]
