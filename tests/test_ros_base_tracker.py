"""The diff-drive tracker: a unicycle fed its Twist follows the planned base path, from an offset start too."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geometry import planar_pose
from app.robot.trajectory import JointTrajectory
from app.ros.base_tracker import BaseTracker


def _lane(speed_m_per_s: float = 0.2, duration_s: float = 6.0) -> JointTrajectory:
    """The base driving straight along +y (yaw 90°) at a constant speed after 1 s standing."""
    t = np.arange(0.0, duration_s, 0.01)
    y = np.where(t < 1.0, 0.0, speed_m_per_s * (t - 1.0))
    Ts = np.array([planar_pose(0.3, float(v), math.pi / 2) for v in y])
    n = t.size
    return JointTrajectory(times_s=t, q=np.zeros((n, 8)), qd=np.zeros((n, 8)), Ts_world_base=Ts,
                           lamp_on=np.zeros(n, bool), lamp_speed_m_per_s=np.zeros(n),
                           part_index=np.zeros(n, np.int64))  # fmt: skip


def _drive(tracker: BaseTracker, start: tuple[float, float, float], duration_s: float) -> np.ndarray:
    """Integrate a unicycle at 100 Hz with the tracker's Twist renewed at 20 Hz; the poses (x, y, yaw)."""
    x, y, yaw = start
    v = w = 0.0
    out = []
    for k in range(int(duration_s / 0.01)):
        t = k * 0.01
        if k % 5 == 0:
            v, w = tracker.command(t, planar_pose(x, y, yaw))
        x, y, yaw = x + v * math.cos(yaw) * 0.01, y + v * math.sin(yaw) * 0.01, yaw + w * 0.01
        out.append((t, x, y, yaw))
    return np.array(out)


def test_follows_a_lane_on_time():
    """Started on the path: within 5 mm of the reference all along, and settled at its end."""
    tracker = BaseTracker(_lane())
    run = _drive(tracker, (0.3, 0.0, math.pi / 2), 7.0)
    ref = np.array([tracker.reference(t)[:2] for t in run[:, 0]])
    assert np.max(np.linalg.norm(run[:, 1:3] - ref, axis=1)) < 0.005
    assert tracker.settled(planar_pose(*run[-1, 1:]))


def test_converges_from_an_offset_start():
    """Started 3 cm aside and 0.1 rad off: the cross-track error is below 5 mm after 3 s of driving."""
    tracker = BaseTracker(_lane())
    run = _drive(tracker, (0.33, 0.0, math.pi / 2 + 0.1), 6.0)
    late = run[:, 0] > 4.0
    assert np.max(np.abs(run[late, 1] - 0.3)) < 0.005


def test_lag_takes_the_reference_later():
    """With lag τ the reference at t is the path's pose at t − τ (the arm's feed-forward lead undone)."""
    traj = _lane()
    plain, lagged = BaseTracker(traj), BaseTracker(traj, lag_s=0.3)
    assert lagged.reference(3.0)[1] == pytest.approx(plain.reference(2.7)[1], abs=1e-9)
    assert lagged.reference(3.0)[3] == pytest.approx(0.2, rel=1e-6)
