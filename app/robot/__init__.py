"""The robot side: our Fetch URDF in Pinocchio, lamp IK, timing, base placement and the simulated backend."""

from app.robot.backend import RobotBackend
from app.robot.base_placement import BasePart, ObstacleBox, make_box_collision_checker, plan_base_parts
from app.robot.ik import IkParams, IkResult, LampIk
from app.robot.kinematics import (
    INITIAL_POSE,
    LAMP_FRAME,
    PLANNER_JOINTS,
    TUCK_POSE,
    FetchKinematics,
    rotation_to_wxyz,
    wxyz_from_xyzw,
)
from app.robot.sim_backend import ExecutionResult, SimParams, SimulatedFetch
from app.robot.timing import JointTrajectory, SpeedChange, TimedPath, TimingParams, base_drive, time_lamp_path, transfer

__all__ = [
    "INITIAL_POSE",
    "LAMP_FRAME",
    "PLANNER_JOINTS",
    "TUCK_POSE",
    "BasePart",
    "ExecutionResult",
    "FetchKinematics",
    "IkParams",
    "IkResult",
    "JointTrajectory",
    "LampIk",
    "ObstacleBox",
    "RobotBackend",
    "SimParams",
    "SimulatedFetch",
    "SpeedChange",
    "TimedPath",
    "TimingParams",
    "base_drive",
    "make_box_collision_checker",
    "plan_base_parts",
    "rotation_to_wxyz",
    "time_lamp_path",
    "transfer",
    "wxyz_from_xyzw",
]
