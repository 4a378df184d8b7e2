"""The robot-backend interface: what the job layer needs from any robot (the simulated Fetch, a Fetch on ROS).

A backend runs one timed job — the whole job's joint trajectory (torso + arm), its base motion and its lamp
on/off, all in one :class:`~app.robot.trajectory.JointTrajectory` — and streams what the robot *measured* while
doing it: joint positions, the base pose and the lamp state, each with its timestamp. The job layer turns
those into lamp poses (forward kinematics of our URDF) and dose; a backend never computes dose.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Protocol

import numpy as np
import numpy.typing as npt

from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MeasuredState:
    """One measured state of the robot during a job."""

    t_s: float
    """Time since the job's start, from the robot's clock (message stamps on ROS) [s]."""
    q: FloatArray
    """Measured planner joints (torso + 7 arm joints, PLANNER_JOINTS order), shape (8,) [m, rad]."""
    T_world_base: FloatArray
    """Measured base pose in the world (= base at the scan) frame, shape (4, 4)."""
    lamp_on: bool
    """Measured lamp state (the relay's feedback on a real robot)."""


StateCallback = Callable[[MeasuredState], None]
"""on_state(state): called for every measured state, in time order, from the backend's thread."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunOutcome:
    """How a backend's run ended."""

    duration_s: float
    """Robot time from the first to the last measured state [s]."""
    completed_fraction: float
    """Fraction of the trajectory's duration executed, in [0, 1]."""
    stopped: bool
    """True when the run ended early: stop(), a fault, a lost connection."""
    fault: str | None = None
    """What ended the run early, in plain words (None for stop() or a completed run)."""
    notes: tuple[str, ...] = ()
    """What the backend observed worth reporting (e.g. the adaptive speed's slowest progress rate)."""


class RobotBackend(Protocol):
    """What the app needs from a robot."""

    @property
    def name(self) -> str:
        """The robot's name for reports: "sim", or its address (e.g. the rosbridge URL)."""
        ...

    @property
    def controller_lag_s(self) -> float:
        """The joint controller's time constant [s]: the job commands each pose this far ahead (feed-forward)."""
        ...

    @property
    def paced(self) -> bool:
        """True when the robot runs in real time regardless of any requested time scale (a real robot)."""
        ...

    def run_job(self, trajectory: JointTrajectory, *, on_state: StateCallback) -> RunOutcome:
        """Run the timed job (blocking) from the robot's measured state, calling on_state for every measurement.

        Lamp switching follows ``trajectory.lamp_on``. Faults end the run with ``stopped`` and ``fault`` set
        (the lamp off); what was measured up to then has been handed to on_state.
        """
        ...

    def stop(self) -> None:
        """Stop now (thread-safe): motion halted, lamp off; run_job returns with what was measured so far."""
        ...
