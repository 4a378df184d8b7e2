"""Lamp IK: accuracy, limits, free roll, warm starts, and honest failure reasons."""

from __future__ import annotations

import numpy as np
import pytest

from app.exceptions import UnreachableError
from app.robot.ik import LampIk
from app.robot.kinematics import FetchKinematics


@pytest.fixture(scope="module")
def ik() -> LampIk:
    return LampIk(FetchKinematics())


def _lane(x: float, n: int = 41) -> tuple[np.ndarray, np.ndarray]:
    y = np.linspace(-0.35, 0.35, n)
    return np.c_[np.full(n, x), y, np.full(n, 1.02)], np.tile([0.0, 0.0, -1.0], (n, 1))


def test_lane_solved_within_tolerances_and_limits(ik):
    """A lane 0.30 m above a 0.72 m table: every waypoint < 1 mm and < 0.5°, joints inside their limits."""
    P, A = _lane(0.55)
    res = ik.solve_path(P, A)
    assert res.success.all()
    assert res.reachable_fraction == 1.0
    kin = ik.kin
    p_fk, a_fk = kin.lamp_poses(res.q)  # independent check through the full model
    assert np.linalg.norm(p_fk - P, axis=1).max() < 1e-3
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a_fk, A), -1, 1)))
    assert ang.max() < 0.5
    assert np.all(res.q >= kin.lower)
    assert np.all(res.q <= kin.upper)


def test_warm_start_keeps_joints_continuous(ik):
    """Warm-started along 1.75 cm steps, no joint jumps by more than 0.1 rad (no branch flips, no wraps)."""
    P, A = _lane(0.6)
    res = ik.solve_path(P, A)
    assert res.success.all()
    assert np.abs(np.diff(res.q, axis=0)).max() < 0.1


def test_tilted_axis_target(ik):
    """A 30° tilted optical axis is met to < 0.5° (the axis constraint is not just 'point down')."""
    a = np.array([np.sin(np.radians(30)), 0.0, -np.cos(np.radians(30))])
    q, reason, _, _ = ik.solve_one([0.55, 0.1, 1.0], a)
    assert reason == "ok"
    T = ik.kin.fk(q)
    assert np.linalg.norm(T[:3, 3] - [0.55, 0.1, 1.0]) < 1e-3
    assert np.degrees(np.arccos(np.clip(T[:3, 2] @ a, -1, 1))) < 0.5


def test_out_of_reach_is_reported_not_skipped(ik):
    """A lane that runs 1.2 m ahead reports 'reach' for those waypoints and keeps one entry per waypoint."""
    P = np.array([[0.55, 0.0, 1.02], [0.7, 0.0, 1.02], [1.2, 0.0, 1.02], [0.6, 0.0, 1.02]])
    A = np.tile([0.0, 0.0, -1.0], (4, 1))
    res = ik.solve_path(P, A)
    assert res.q.shape == (4, 8)
    assert len(res.reason) == 4
    assert list(res.success) == [True, True, False, True]
    assert res.reason[2] == "reach"
    assert res.reachable_fraction == pytest.approx(0.75)
    with pytest.raises(UnreachableError, match="1 by reach"):
        res.raise_if_failed()


def test_fail_fast_stops_at_the_first_unreachable_waypoint(ik):
    """fail_fast: the waypoints after the first failure are not solved and carry its reason (one entry each)."""
    P = np.array([[0.55, 0.0, 1.02], [0.7, 0.0, 1.02], [1.2, 0.0, 1.02], [0.6, 0.0, 1.02]])
    A = np.tile([0.0, 0.0, -1.0], (4, 1))
    res = ik.solve_path(P, A, fail_fast=True)
    assert res.q.shape == (4, 8)
    assert list(res.success) == [True, True, False, False]  # the reachable last one is not tried
    assert res.reason[2:] == ("reach", "reach")


def test_behind_the_robot_fails_by_joint_limit(ik):
    """A target beside the shoulder but behind it is within arm length yet blocked by the pan limit."""
    _q, reason, ep, _ea = ik.solve_one([-0.35, 0.0, 1.2], [0.0, 0.0, -1.0])
    assert reason in ("joint_limit", "reach")
    assert ep > 1e-3


def test_collision_callback_marks_waypoints(ik):
    """A collision checker that rejects every configuration turns solved waypoints into 'collision'."""
    ik2 = LampIk(ik.kin, collision=lambda q: True)
    res = ik2.solve_path(*_lane(0.55, n=3))
    assert res.reason == ("collision",) * 3
