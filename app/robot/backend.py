"""The robot-backend interface: send a joint trajectory, stream joint states, stop (sim now, ROS later)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import numpy.typing as npt

from app.robot.timing import JointTrajectory

FloatArray = npt.NDArray[np.float64]

JointStateCallback = Callable[[float, FloatArray, FloatArray, FloatArray, FloatArray, bool], None]
"""on_joint_state(t_s, q (8,), T_world_base (4, 4), lamp_position_m (3,), lamp_axis (3,), lamp_on), world frame."""


class RobotBackend(Protocol):
    """What the app needs from a robot: execute a trajectory while streaming joint states, and an e-stop."""

    def execute(self, trajectory: JointTrajectory, *, on_joint_state: JointStateCallback | None = None) -> object:
        """Run the trajectory (blocking), calling on_joint_state for every published joint state."""
        ...

    def stop(self) -> None:
        """Stop now (thread-safe); what was executed so far is kept."""
        ...
