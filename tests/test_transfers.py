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


def _drive_s(distance_m: float, v_max: float, a_max: float) -> float:
    """Rest-to-rest time of a trapezoidal (or triangular) profile: the analytic truth."""
    v_peak = min(v_max, math.sqrt(distance_m * a_max))
    return 2 * v_peak / a_max + max(0.0, distance_m - v_peak**2 / a_max) / v_peak


def test_short_slide_back_along_the_heading_is_driven_backwards() -> None:
    """0.25 m straight behind the base: driven in reverse, no half turn there and back (that was 2 × 4.4 s)."""
    from app.robot.transfers import base_drive

    prm = TimingParams()
    T0 = planar_pose(1.42, 0.48, -math.pi / 2)
    T1 = planar_pose(1.42, 0.73, -math.pi / 2)  # 0.25 m behind it (the base faces −y)
    drive = base_drive(Q_A, T0, T1)
    yaw = np.arctan2(drive.Ts_world_base[:, 1, 0], drive.Ts_world_base[:, 0, 0])
    np.testing.assert_allclose(yaw, -math.pi / 2, atol=1e-9)  # never turns
    np.testing.assert_allclose(drive.Ts_world_base[-1], T1, atol=1e-9)
    step = np.diff(drive.Ts_world_base[:, :2, 3], axis=0)
    assert np.all(step[:, 1] >= -1e-12)  # moves towards +y all the way: backwards
    assert drive.times_s[-1] == pytest.approx(_drive_s(0.25, prm.base_speed_m_per_s, prm.base_accel_m_per_s2), abs=0.02)


def test_long_leg_behind_the_base_is_driven_facing_it() -> None:
    """Beyond base_reverse_max_m the base turns round (its laser faces forwards), drives, and turns back."""
    from app.robot.transfers import base_drive

    prm = TimingParams()
    T0 = planar_pose(0.0, 0.0, 0.0)
    T1 = planar_pose(-2.0, 0.0, 0.0)
    drive = base_drive(Q_A, T0, T1)
    yaw = np.arctan2(drive.Ts_world_base[:, 1, 0], drive.Ts_world_base[:, 0, 0])
    assert np.max(np.abs(yaw)) == pytest.approx(math.pi, abs=1e-6)
    half_turn_s = _drive_s(math.pi, prm.base_yaw_rate_rad_per_s, prm.base_yaw_accel_rad_per_s2)
    expected = 2 * half_turn_s + _drive_s(2.0, prm.base_speed_m_per_s, prm.base_accel_m_per_s2)
    assert drive.times_s[-1] == pytest.approx(expected, abs=0.05)
    never = base_drive(Q_A, T0, planar_pose(-0.3, 0.0, 0.0), params=TimingParams(base_reverse_max_m=0.0))
    assert never.times_s[-1] == pytest.approx(
        2 * half_turn_s + _drive_s(0.3, prm.base_speed_m_per_s, prm.base_accel_m_per_s2), abs=0.05
    )
