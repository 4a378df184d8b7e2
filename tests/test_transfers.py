"""Lamp-off moves: the sweep's U-turn round a table's end with the arm moving meanwhile."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geometry import planar_pose, wrap_angle
from app.robot.fetch import kinematics
from app.robot.trajectory import TimingParams
from app.robot.transfers import u_turn

Q_A = np.array([0.26, 1.14, -0.69, 1.28, 0.55, -0.96, 2.01, 0.0])
Q_B = np.array([0.20, 0.43, -1.02, 1.89, 1.30, -0.57, 1.97, 0.0])
T_FROM = planar_pose(0.079, -0.498, -math.pi / 2)
T_TO = planar_pose(1.40, -0.798, math.pi / 2)


def _turn(beyond_m: float = 0.0):
    turn = u_turn(Q_A, Q_B, T_FROM, T_TO, velocity_limit=kinematics().velocity_limit, beyond_m=beyond_m)
    assert turn is not None
    return turn


def test_u_turn_arrives_at_the_other_side_with_the_arm_there() -> None:
    """The U-turn ends at the second pose (facing back) with the arm at its configuration, lamp off."""
    turn = _turn()
    np.testing.assert_allclose(turn.Ts_world_base[-1], T_TO, atol=1e-9)
    np.testing.assert_allclose(turn.Ts_world_base[0], T_FROM, atol=1e-9)
    np.testing.assert_allclose(turn.q[-1], Q_B, atol=1e-6)
    np.testing.assert_allclose(turn.q[0], Q_A, atol=1e-6)
    assert not turn.lamp_on.any()


@pytest.mark.parametrize("beyond_m", [0.0, 0.3])
def test_u_turn_drives_forward_within_the_base_limits(beyond_m: float) -> None:
    """The base only drives forward along its heading (a differential drive), within its speed and yaw-rate limits."""
    turn = _turn(beyond_m)
    prm = TimingParams()
    xy = turn.Ts_world_base[:, :2, 3]
    yaw = np.arctan2(turn.Ts_world_base[:, 1, 0], turn.Ts_world_base[:, 0, 0])
    dt = np.diff(turn.times_s)
    step = np.diff(xy, axis=0)
    heading = np.column_stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])])
    along = np.einsum("ij,ij->i", step, heading)
    sideways = np.abs(step[:, 0] * heading[:, 1] - step[:, 1] * heading[:, 0])
    assert np.all(along >= -1e-9)  # never backwards
    assert np.all(sideways <= 0.02 * np.linalg.norm(step, axis=1) + 1e-4)  # along the heading (chord of the arc)
    assert np.max(np.linalg.norm(step, axis=1) / dt) <= prm.base_speed_m_per_s * 1.01
    yaw_rate = np.abs([wrap_angle(float(d)) for d in np.diff(yaw)]) / dt
    assert np.max(yaw_rate) <= prm.base_yaw_rate_rad_per_s * 1.01
    # The farthest point past the first pose's end: the half circle's radius plus the extra run.
    reach = float(np.max(-(xy[:, 1] - T_FROM[1, 3])))
    assert reach == pytest.approx(0.3 + beyond_m + (1.40 - 0.079) / 2, abs=0.01)


def test_u_turn_refuses_poses_that_do_not_face_back() -> None:
    """Two poses facing the same way (or on top of each other) are no U-turn: None."""
    vlim = kinematics().velocity_limit
    assert u_turn(Q_A, Q_B, T_FROM, planar_pose(1.4, -0.798, -math.pi / 2), velocity_limit=vlim) is None
    assert u_turn(Q_A, Q_B, T_FROM, planar_pose(0.079, -0.498, math.pi / 2), velocity_limit=vlim) is None
