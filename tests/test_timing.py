"""Time parameterization: every joint limit holds (finite differences), lanes run at the commanded speed."""

from __future__ import annotations

import numpy as np
import pytest

from app.exceptions import UnreachableError
from app.geometry import planar_pose
from app.lamp_path import LampWaypoints
from app.robot.ik import LampIk
from app.robot.kinematics import INITIAL_POSE, FetchKinematics
from app.robot.lamp_timing import time_lamp_path
from app.robot.trajectory import ACCELERATION_LIMITS, JointTrajectory, TimingParams
from app.robot.transfers import base_drive, transfer


@pytest.fixture(scope="module")
def ik() -> LampIk:
    return LampIk(FetchKinematics())


def _boustrophedon(speed: float, xs=(0.5, 0.55, 0.6), half=0.25, run_up=0.2) -> LampWaypoints:
    P, on = [], []
    for i, x in enumerate(xs):
        sg = 1 if i % 2 == 0 else -1
        P += [
            [x, -(half + run_up) * sg, 1.02],
            [x, -half * sg, 1.02],
            [x, half * sg, 1.02],
            [x, (half + run_up) * sg, 1.02],
        ]
        on += [False, True, False, False]
    on = on[:-1]
    W = len(P)
    return LampWaypoints(
        positions_m=np.array(P),
        axes=np.tile([0, 0, -1.0], (W, 1)),
        speed_m_per_s=np.full(W - 1, speed),
        on_surface=np.array(on),
    )


def _check_limits(kin: FetchKinematics, tr: JointTrajectory) -> None:
    dt = np.diff(tr.times_s)
    v = np.diff(tr.q, axis=0) / dt[:, None]
    a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
    assert np.all(np.abs(v) <= kin.velocity_limit * (1 + 1e-6))
    assert np.all(np.abs(a) <= ACCELERATION_LIMITS * (1 + 1e-6))
    assert np.all(tr.q >= kin.lower - 1e-9)
    assert np.all(tr.q <= kin.upper + 1e-9)


def test_timed_lanes_respect_every_limit_and_hold_speed(ik):
    """Finite differences of q stay within the limits.

    On lanes the lamp (FK) runs at 0.19 m/s or at a reported lower speed.
    """
    wp = _boustrophedon(0.19)
    tp = time_lamp_path(ik, wp, np.eye(4))
    tr = tp.trajectory
    _check_limits(ik.kin, tr)
    assert tp.max_path_deviation_m < 1e-3
    p, _ = ik.kin.lamp_poses(tr.q)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(tr.times_s)
    # Samples whose lamp is strictly inside a lane (|y| < 0.3 m, x on a lane line):
    mid = 0.5 * (p[1:] + p[:-1])
    inside = (np.abs(mid[:, 1]) < 0.24) & (np.min(np.abs(mid[:, :1] - np.array([0.5, 0.55, 0.6])), axis=1) < 1e-3)
    assert inside.sum() > 300
    floor = min([0.19] + [c.achieved_m_per_s for c in tp.speed_changes])
    assert np.all(speed[inside] <= 0.19 * 1.01)
    assert np.all(speed[inside] >= floor * 0.99)  # never slower than what the report says
    assert np.mean(np.abs(speed[inside] - 0.19) < 0.19 * 0.01) > 0.8
    assert tr.qd[0] == pytest.approx(np.zeros(8))
    assert tr.qd[-1] == pytest.approx(np.zeros(8), abs=1e-9)


def test_too_fast_lane_is_slowed_and_reported(ik):
    """A 2 m/s lane exceeds the joint velocity limits: it is lowered, reported, and the limits still hold."""
    tp = time_lamp_path(ik, _boustrophedon(2.0, xs=(0.5,)), np.eye(4))
    assert len(tp.speed_changes) == 1
    ch = tp.speed_changes[0]
    assert ch.segment == 1
    assert ch.commanded_m_per_s == 2.0
    assert 0.05 < ch.achieved_m_per_s < 2.0
    assert "slowed" in tp.summary()
    _check_limits(ik.kin, tp.trajectory)
    # On the lane (FK of the timed joints), the lamp never runs faster than the speed the report gives.
    p, _ = ik.kin.lamp_poses(tp.trajectory.q)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(tp.trajectory.times_s)
    mid = 0.5 * (p[1:] + p[:-1])
    on_lane = (np.abs(mid[:, 1]) < 0.24) & (np.abs(mid[:, 0] - 0.5) < 1e-3)
    assert on_lane.sum() > 100
    assert speed[on_lane].max() <= ch.achieved_m_per_s * 1.01
    on_lane = np.abs(tp.trajectory.lamp_speed_m_per_s - ch.achieved_m_per_s) < 1e-3
    assert on_lane.sum() > 10  # the lowered speed is actually held on the lane


def test_world_frame_and_base_pose(ik):
    """The same lane in the world, with the base moved and turned, gives the same joint motion."""
    wp = _boustrophedon(0.19, xs=(0.5,))
    T = planar_pose(1.0, -2.0, 0.7)
    P_w = wp.positions_m @ T[:3, :3].T + T[:3, 3]
    A_w = wp.axes @ T[:3, :3].T
    wp_w = LampWaypoints(positions_m=P_w, axes=A_w, speed_m_per_s=wp.speed_m_per_s, on_surface=wp.on_surface)
    a = time_lamp_path(ik, wp, np.eye(4)).trajectory
    b = time_lamp_path(ik, wp_w, T).trajectory
    assert a.duration_s == pytest.approx(b.duration_s, rel=1e-3)  # IK converges to within 0.1 mm either way
    n = min(a.q.shape[0], b.q.shape[0])
    np.testing.assert_allclose(a.q[:n], b.q[:n], atol=2e-2)
    np.testing.assert_allclose(b.Ts_world_base[0], T)


def test_unreachable_path_raises_with_segments(ik):
    """A lane reaching 1.2 m ahead raises UnreachableError naming the reason and the segments."""
    P = np.array([[0.5, -0.2, 1.02], [0.5, 0.2, 1.02], [1.2, 0.2, 1.02]])
    wp = LampWaypoints(
        positions_m=P,
        axes=np.tile([0, 0, -1.0], (3, 1)),
        speed_m_per_s=np.array([0.2, 0.2]),
        on_surface=np.array([True, False]),
    )
    with pytest.raises(UnreachableError, match=r"by reach.*segments \[1\]"):
        time_lamp_path(ik, wp, np.eye(4))


def test_transfer_and_base_drive_within_limits(ik):
    """The ruckig transfer ends at the target at rest within limits; the base drive ends at the new pose."""
    tr = transfer(np.zeros(8), INITIAL_POSE, np.eye(4), velocity_limit=ik.kin.velocity_limit)
    np.testing.assert_allclose(tr.q[-1], INITIAL_POSE, atol=1e-6)
    _check_limits(ik.kin, tr)
    assert not tr.lamp_on.any()
    T1 = planar_pose(1.0, 0.5, np.pi / 2)
    drive = base_drive(INITIAL_POSE, np.eye(4), T1)
    np.testing.assert_allclose(drive.Ts_world_base[-1], T1, atol=1e-9)
    step = np.linalg.norm(np.diff(drive.Ts_world_base[:, :2, 3], axis=0), axis=1) / np.diff(drive.times_s)
    assert step.max() <= TimingParams().base_speed_m_per_s + 1e-6
    acc = np.abs(np.diff(step)) / np.diff(drive.times_s)[1:]
    assert acc.max() <= TimingParams().base_accel_m_per_s2 * 1.05
    joined = JointTrajectory.concatenate([tr, drive])
    assert np.all(np.diff(joined.times_s) > 0)
