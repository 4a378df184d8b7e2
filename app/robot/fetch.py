"""The Fetch models shared by planning and execution, loaded once, and forward kinematics of a trajectory."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from app.lamp_path import LampPath

if TYPE_CHECKING:
    from app.robot.ik import LampIk
    from app.robot.kinematics import FetchKinematics
    from app.robot.trajectory import JointTrajectory


@functools.cache
def kinematics() -> FetchKinematics:
    """The Fetch kinematics from our URDF (loaded once)."""
    from app.robot.kinematics import FetchKinematics

    return FetchKinematics()


@functools.cache
def lamp_ik() -> LampIk:
    """The lamp IK without collision checks (used for reach maps)."""
    from app.robot.ik import LampIk

    return LampIk(kinematics())


def lamp_path_from_trajectory(traj: JointTrajectory) -> LampPath:
    """World-frame lamp poses through forward kinematics of a joint trajectory (base pose per sample)."""
    kin = kinematics()
    p_b, a_b = kin.lamp_poses(traj.q)
    Ts = traj.Ts_world_base
    p_w = np.einsum("tij,tj->ti", Ts[:, :3, :3], p_b) + Ts[:, :3, 3]
    a_w = np.einsum("tij,tj->ti", Ts[:, :3, :3], a_b)
    return LampPath(times_s=traj.times_s, positions_m=p_w, axes=a_w, lamp_on=traj.lamp_on)
