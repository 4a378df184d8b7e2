"""Timing a lamp path: lamp waypoints (world) → dense IK → a joint trajectory at the planned lamp speed.

Lamp paths go through TOPP-RA (toppra) on the dense IK samples, with the arc length as a virtual joint whose
velocity limit is the commanded lamp speed; the result is checked by finite differences against the joint
limits and re-timed tighter where it overshoots.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import toppra
import toppra.algorithm
import toppra.constraint

from app.exceptions import InputError, UnreachableError
from app.lamp_path import LampWaypoints
from app.robot.ik import IkResult, LampIk
from app.robot.kinematics import PLANNER_JOINTS
from app.robot.trajectory import JointTrajectory, TimingParams

FloatArray = npt.NDArray[np.float64]
logging.getLogger("toppra").setLevel(logging.WARNING)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SpeedChange:
    """An on-surface segment whose commanded speed the arm cannot hold: it was lowered."""

    segment: int
    """Index of the segment in the LampWaypoints."""
    commanded_m_per_s: float
    achieved_m_per_s: float
    limiting_joint: str
    """The joint whose velocity limit binds."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class TimedPath:
    """The result of timing one part's lamp path."""

    trajectory: JointTrajectory
    ik: IkResult
    """IK of the dense samples along the path."""
    sample_segment: npt.NDArray[np.int64]
    """Waypoint segment of each dense IK sample, shape (S,)."""
    speed_changes: tuple[SpeedChange, ...]
    """Lanes slowed below their commanded speed (empty when every speed holds)."""
    max_path_deviation_m: float
    """Largest distance of the timed lamp (FK of the trajectory) from the straight-segment path [m]."""

    def summary(self) -> str:
        """One line about speed changes."""
        if not self.speed_changes:
            return "every lane runs at its commanded speed"
        worst = min(self.speed_changes, key=lambda c: c.achieved_m_per_s / c.commanded_m_per_s)
        return (
            f"{len(self.speed_changes)} lane segment(s) slowed to respect joint velocity limits; worst: segment"
            f" {worst.segment} from {worst.commanded_m_per_s:.3f} to {worst.achieved_m_per_s:.3f} m/s"
            f" ({worst.limiting_joint}); the dose is recomputed from the actual motion"
        )


def fillet_corners(waypoints: LampWaypoints, *, radius_m: float = 0.03) -> tuple[LampWaypoints, npt.NDArray[np.int64]]:
    """Round the corners between two off-surface segments (turn-arounds) with circular arcs.

    A sharp corner would force the lamp to stop there and makes the joint path's curvature spike; lanes
    (on-surface segments) and the joins between a lane and its run-up/run-out stay exactly as planned.
    """
    P, A = waypoints.positions_m, waypoints.axes
    v, on = waypoints.speed_m_per_s, waypoints.on_surface
    pts, axs, spd, srf, orig = [P[0]], [A[0]], [], [], []
    for i in range(1, P.shape[0] - 1):
        a, b = P[i] - P[i - 1], P[i + 1] - P[i]
        la, lb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
        cosang = float(a @ b / (la * lb)) if la > 1e-9 and lb > 1e-9 else 1.0
        if on[i - 1] or on[i] or cosang > np.cos(np.radians(5)):
            pts.append(P[i])
            axs.append(A[i])
            spd.append(v[i - 1])
            srf.append(on[i - 1])
            orig.append(i - 1)
            continue
        ua, ub = a / la, b / lb
        half = 0.5 * np.arccos(np.clip(cosang, -1.0, 1.0))  # half the turning angle
        cut = min(radius_m * np.tan(half), 0.45 * la, 0.45 * lb)
        r = cut / np.tan(half)
        p0, p1 = P[i] - ua * cut, P[i] + ub * cut
        bis = ub - ua
        centre = P[i] + bis / np.linalg.norm(bis) * (r / np.cos(half))
        n_arc = max(2, int(np.ceil(2 * half * r / 0.005)))
        e0, e1 = p0 - centre, p1 - centre
        ang = np.arccos(np.clip(e0 @ e1 / (np.linalg.norm(e0) * np.linalg.norm(e1)), -1, 1))
        for t in np.linspace(0.0, 1.0, n_arc + 1):
            # slerp between e0 and e1 keeps the arc on the circle
            e = (np.sin((1 - t) * ang) * e0 + np.sin(t * ang) * e1) / np.sin(ang)
            pts.append(centre + e)
            axs.append(A[i])
            spd.append(v[i - 1] if t == 0.0 else v[i])
            srf.append(False)
            orig.append(i - 1 if t == 0.0 else i)
    pts.append(P[-1])
    axs.append(A[-1])
    spd.append(v[-1])
    srf.append(on[-1])
    orig.append(P.shape[0] - 2)
    rounded = LampWaypoints(
        positions_m=np.array(pts), axes=np.array(axs), speed_m_per_s=np.array(spd), on_surface=np.array(srf)
    )
    return rounded, np.array(orig, dtype=np.int64)


def densify(waypoints: LampWaypoints, step_m: float) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
    """Points every ≤ step_m along the straight segments (waypoints included), their axes and segment index.

    The axis is interpolated linearly and renormalised between waypoints. Segment index k labels the
    interval from dense sample k to k+1 (the last sample repeats the last segment).
    """
    P, A = waypoints.positions_m, waypoints.axes
    pts, axs, seg = [P[:1]], [A[:1]], []
    for i in range(P.shape[0] - 1):
        n = max(1, int(np.ceil(np.linalg.norm(P[i + 1] - P[i]) / step_m)))
        u = np.linspace(0.0, 1.0, n + 1)[1:, None]
        pts.append(P[i] + u * (P[i + 1] - P[i]))
        a = A[i] + u * (A[i + 1] - A[i])
        axs.append(a / np.linalg.norm(a, axis=1, keepdims=True))
        seg += [i] * n
    seg.append(seg[-1])
    return np.vstack(pts), np.vstack(axs), np.array(seg, dtype=np.int64)


def to_base(T_world_base: FloatArray, positions_m: FloatArray, axes: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World-frame lamp positions and axes → base frame."""
    T = np.asarray(T_world_base, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"T_world_base must be 4x4; got {T.shape}")
    R, t = T[:3, :3], T[:3, 3]
    return (positions_m - t) @ R, axes @ R


def time_lamp_path(
    ik: LampIk,
    waypoints: LampWaypoints,
    T_world_base: FloatArray,
    *,
    q_start: npt.ArrayLike | None = None,
    params: TimingParams | None = None,
    part_index: int = 0,
    fail_fast: bool = False,
) -> TimedPath:
    """IK and time-parameterize one part's lamp path (the base stands still at T_world_base).

    Args:
        ik: The lamp IK solver (holds the kinematics).
        waypoints: The lamp path in the world frame.
        T_world_base: The base pose for this part, 4x4.
        q_start: Warm start for the first waypoint (e.g. the previous part's last q); None = cold start.
        params: Timing settings.
        part_index: Written into the trajectory's part_index.
        fail_fast: Give up at the first unreachable lamp sample (the error then names only the segments up to
            it): for callers that try several base poses.

    Returns:
        TimedPath: the trajectory (lamp on throughout, starting and ending at rest), IK details, speed changes.

    Raises:
        UnreachableError: Some dense sample has no IK solution; the message says which segments and why.
    """
    prm = params or TimingParams()
    kin = ik.kin
    rounded, seg_orig = fillet_corners(waypoints, radius_m=prm.corner_radius_m)
    P_w, A_w, seg_r = densify(rounded, prm.step_m)
    seg = seg_orig[seg_r]
    P_b, A_b = to_base(T_world_base, P_w, A_w)
    res = ik.solve_path(P_b, A_b, q_start=q_start, fail_fast=fail_fast)
    _raise_if_unreached(res, seg, part_index)
    P_w, A_w, seg_r, res = _refine_fast_stretches(ik, T_world_base, P_w, A_w, seg_r, res, prm.max_joint_jump_rad)
    seg = seg_orig[seg_r]
    _raise_if_reconfiguring(res, seg, prm.max_joint_jump_rad, part_index)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P_w, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    s, Q = s[keep], res.q[keep]
    vmax = kin.velocity_limit * prm.velocity_scale
    amax = prm.acceleration_limits * prm.acceleration_scale
    # Per-segment commanded speed; on lanes, lowered to the joint-velocity cap so the lane speed stays constant.
    path = toppra.SplineInterpolator(s, Q)
    dq_ds = np.abs(path(s, 1))
    seg_rk = seg_r[keep]
    v_seg, changes = _cap_lane_speeds(rounded, seg_orig, seg_rk, vmax / np.maximum(dq_ds, 1e-12))
    # The arc length is a virtual 9th joint (ds/ds = 1): its velocity limit is the lamp speed.
    path9 = toppra.SplineInterpolator(s, np.column_stack([Q, s]))
    grid = np.sort(np.concatenate([s, 0.5 * (s[1:] + s[:-1])]))  # constraints checked between IK samples too
    ts, X, Xd = _time_within_limits(
        s,
        v_seg[seg_rk],
        path9,
        grid,
        vmax=vmax,
        amax=amax,
        hard_v=kin.velocity_limit,
        hard_a=prm.acceleration_limits,
        dt_s=prm.sample_dt_s,
        part_index=part_index,
    )
    q, qd = X[:, :8], Xd[:, :8]
    # Lanes where the acceleration limits (curvature of the joint path) still pull the speed down: report them.
    seg_t = seg_rk[np.clip(np.searchsorted(s, X[:, 8], side="right") - 1, 0, len(s) - 1)]
    changes += _acceleration_limited_lanes(rounded, seg_orig, seg_t, v_seg, np.abs(Xd[:, 8]), changes)
    p_fk, _ = kin.lamp_poses(q)
    dev = _deviation_from_polyline(p_fk, P_b)
    traj = JointTrajectory(
        times_s=ts,
        q=q,
        qd=qd,
        Ts_world_base=np.broadcast_to(np.asarray(T_world_base, float), (ts.size, 4, 4)).copy(),
        lamp_on=np.ones(ts.size, dtype=bool),
        lamp_speed_m_per_s=np.abs(Xd[:, 8]),
        part_index=np.full(ts.size, part_index, dtype=np.int64),
    )
    return TimedPath(
        trajectory=traj, ik=res, sample_segment=seg, speed_changes=tuple(changes), max_path_deviation_m=dev
    )


def _raise_if_unreached(res: IkResult, seg: npt.NDArray[np.int64], part_index: int) -> None:
    """Raise UnreachableError naming the waypoint segments of the dense samples that have no IK solution."""
    if not np.all(res.success):
        bad = sorted({int(seg[i]) for i in np.flatnonzero(~res.success)})
        raise UnreachableError(
            f"part {part_index}: {res.summary()}; segments {bad[:10]}{' …' if len(bad) > 10 else ''} of the lamp path"
            " cannot be reached from this base pose"
        )


def _raise_if_reconfiguring(res: IkResult, seg: npt.NDArray[np.int64], max_jump: float, part_index: int) -> None:
    """Raise UnreachableError where a joint jumps by more than max_jump between neighbouring dense samples."""
    jumps = np.flatnonzero(np.abs(np.diff(res.q, axis=0)).max(axis=1) > max_jump)
    if jumps.size:
        raise UnreachableError(
            f"part {part_index}: the arm would have to reconfigure mid-path (a joint jumps by more than"
            f" {max_jump} rad between lamp samples {int(jumps[0])} and {int(jumps[0]) + 1}, segment"
            f" {int(seg[jumps[0]])}); a joint limit blocks the continuous solution: move the base or split the part"
        )


def _cap_lane_speeds(
    rounded: LampWaypoints, seg_orig: npt.NDArray[np.int64], seg_rk: npt.NDArray[np.int64], cap_per_joint: FloatArray
) -> tuple[FloatArray, list[SpeedChange]]:
    """Per-segment commanded speeds, each lane's lowered to its joint-velocity cap so the lane speed stays constant.

    Args:
        rounded: The filleted waypoints (their segments' commanded speeds and which are lanes).
        seg_orig: Segment of the original waypoints for each filleted segment.
        seg_rk: Filleted segment of each kept dense sample.
        cap_per_joint: Lamp speed at which each joint reaches its velocity limit, per kept sample, (S, 8) [m/s].

    Returns:
        The speed per filleted segment [m/s] and the reported changes (with the limiting joint).
    """
    cap = np.min(cap_per_joint, axis=1)
    limiting = np.argmin(cap_per_joint, axis=1)
    v_seg = np.array(rounded.speed_m_per_s, dtype=np.float64)
    changes: list[SpeedChange] = []
    for i in np.flatnonzero(rounded.on_surface):
        m = seg_rk == i
        if not np.any(m):
            continue
        k = int(np.argmin(np.where(m, cap, np.inf)))
        if cap[k] < v_seg[i] * (1 - 1e-6):
            changes.append(
                SpeedChange(
                    segment=int(seg_orig[i]),
                    commanded_m_per_s=float(v_seg[i]),
                    achieved_m_per_s=float(cap[k]),
                    limiting_joint=PLANNER_JOINTS[limiting[k]],
                )
            )
            v_seg[i] = cap[k]
    return v_seg, changes


def _lane_velocity_limits(s: FloatArray, v_grid: FloatArray, vmax: FloatArray) -> Callable[[float], FloatArray]:
    """TOPP-RA's velocity limits at path position ss: ±vmax for the joints, ± the lamp speed for the arc length."""

    def vlim(ss: float) -> FloatArray:
        j = min(int(np.searchsorted(s, ss, side="right")) - 1, len(s) - 1)
        out = np.empty((9, 2))
        out[:8, 0], out[:8, 1] = -vmax, vmax
        out[8] = (-v_grid[max(j, 0)], v_grid[max(j, 0)])
        return out

    return vlim


def _time_within_limits(
    s: FloatArray,
    v_grid: FloatArray,
    path9,
    grid: FloatArray,
    *,
    vmax: FloatArray,
    amax: FloatArray,
    hard_v: FloatArray,
    hard_a: FloatArray,
    dt_s: float,
    part_index: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """TOPP-RA within the limits vmax, amax, re-run with tighter limits while the sampled result exceeds hard_v, hard_a.

    TOPP-RA enforces the limits at grid points only; the sampled result is checked by finite differences (as the
    tests do) and the limits of any joint that overshoots are tightened, a few times at most.

    Returns:
        Times (T,) [s], X (T, 9) and Xd (T, 9) (the joints and the arc length, and their rates).
    """
    a_plan = amax.copy()
    attempts = 0
    while True:
        ts, X, Xd = _run_toppra(_lane_velocity_limits(s, v_grid, vmax), a_plan, path9, grid, dt_s, part_index)
        dt = np.maximum(np.diff(ts), 1e-9)
        v_fd = np.abs(np.diff(X[:, :8], axis=0)) / dt[:, None]
        a_fd = np.abs(np.diff(v_fd * np.sign(np.diff(X[:, :8], axis=0)), axis=0)) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
        ratio_a = a_fd.max(axis=0, initial=0.0) / hard_a
        ratio_v = v_fd.max(axis=0, initial=0.0) / hard_v
        if np.all(ratio_a <= 1.0) and np.all(ratio_v <= 1.0):
            return ts, X, Xd
        attempts += 1
        if attempts == 5:
            raise UnreachableError(
                f"part {part_index}: the timed path keeps exceeding the joint limits; ratios"
                f" a {np.round(ratio_a, 3)}, v {np.round(ratio_v, 3)}"
            )
        a_plan = np.where(ratio_a > 1.0, a_plan / np.maximum(ratio_a, 1.0) * 0.97, a_plan)
        if np.any(ratio_v > 1.0):
            vmax = np.where(ratio_v > 1.0, vmax / np.maximum(ratio_v, 1.0) * 0.97, vmax)


def _acceleration_limited_lanes(
    rounded: LampWaypoints,
    seg_orig: npt.NDArray[np.int64],
    seg_t: npt.NDArray[np.int64],
    v_seg: FloatArray,
    lamp_speed_m_per_s: FloatArray,
    already: list[SpeedChange],
) -> list[SpeedChange]:
    """Lanes not already reported whose timed lamp speed dips below 99 % of the commanded one (acceleration)."""
    lowered = {c.segment for c in already}
    changes: list[SpeedChange] = []
    for i in np.flatnonzero(rounded.on_surface):
        m = seg_t == i
        if np.any(m) and int(seg_orig[i]) not in lowered:
            v_min = float(lamp_speed_m_per_s[m].min())
            if v_min < v_seg[i] * 0.99:
                changes.append(
                    SpeedChange(
                        segment=int(seg_orig[i]),
                        commanded_m_per_s=float(v_seg[i]),
                        achieved_m_per_s=v_min,
                        limiting_joint="acceleration",
                    )
                )
    return changes


def _refine_fast_stretches(
    ik: LampIk,
    T_world_base: FloatArray,
    P_w: FloatArray,
    A_w: FloatArray,
    seg: npt.NDArray[np.int64],
    res: IkResult,
    max_jump: float,
    *,
    n_sub: int = 16,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64], IkResult]:
    """Where a joint changes by more than max_jump between dense samples, re-solve n_sub sub-steps from the left.

    Near a singular posture the continuous solution turns fast (e.g. 0.5 rad of upper-arm roll over 1 cm): the
    sub-steps follow it and go into the path, so the spline sees the real joint path and TOPP-RA slows the lamp
    there. If a sub-step still jumps, the stretch is left as it was (the caller reports a reconfiguration).
    """
    jumps = np.flatnonzero(np.abs(np.diff(res.q, axis=0)).max(axis=1) > max_jump)
    if not jumps.size or not np.all(res.success):
        return P_w, A_w, seg, res
    P_b, A_b = to_base(T_world_base, P_w, A_w)
    inserts: dict[int, tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = {}
    for i in jumps:
        q = res.q[i]
        u = np.linspace(0.0, 1.0, n_sub + 1)[1:-1, None]
        pw, aw = P_w[i] + u * (P_w[i + 1] - P_w[i]), A_w[i] + u * (A_w[i + 1] - A_w[i])
        aw /= np.linalg.norm(aw, axis=1, keepdims=True)
        pb, ab = to_base(T_world_base, pw, aw)
        qs, ep, ea = [], [], []
        ok = True
        for k in range(pb.shape[0]):
            q2, r, e1, e2 = ik.solve_one(pb[k], ab[k], q)
            if r != "ok" or np.abs(q2 - q).max() > max_jump / 4:
                ok = False
                break
            qs.append(q2)
            ep.append(e1)
            ea.append(e2)
            q = q2
        q_end, r, e1, e2 = ik.solve_one(P_b[i + 1], A_b[i + 1], q)
        if not ok or r != "ok" or np.abs(q_end - q).max() > max_jump / 4:
            continue
        inserts[int(i)] = (pw, aw, np.array(qs), np.array(ep), np.array(ea))
        res.q[i + 1], res.position_error_m[i + 1], res.axis_error_rad[i + 1] = q_end, e1, e2
    if not inserts:
        return P_w, A_w, seg, res
    Ps, As, ss, qs, eps, eas, oks, rs = [], [], [], [], [], [], [], []
    for i in range(P_w.shape[0]):
        Ps.append(P_w[i : i + 1])
        As.append(A_w[i : i + 1])
        ss.append(seg[i : i + 1])
        qs.append(res.q[i : i + 1])
        eps.append(res.position_error_m[i : i + 1])
        eas.append(res.axis_error_rad[i : i + 1])
        oks.append(res.success[i : i + 1])
        rs.append(res.reason[i])
        if i in inserts:
            pw, aw, qq, ep, ea = inserts[i]
            Ps.append(pw)
            As.append(aw)
            ss.append(np.full(pw.shape[0], seg[i]))
            qs.append(qq)
            eps.append(ep)
            eas.append(ea)
            oks.append(np.ones(pw.shape[0], dtype=bool))
            rs += ["ok"] * pw.shape[0]
    merged = IkResult(
        q=np.vstack(qs),
        success=np.concatenate(oks),
        reason=tuple(rs),
        position_error_m=np.concatenate(eps),
        axis_error_rad=np.concatenate(eas),
    )
    return np.vstack(Ps), np.vstack(As), np.concatenate(ss), merged


def _run_toppra(
    vlim, a_plan: FloatArray, path9, grid: FloatArray, dt_s: float, part_index: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One TOPP-RA solve, sampled uniformly (≤ dt_s) from rest to rest. Returns times, X (T, 9), Xd (T, 9)."""
    a9 = np.concatenate([a_plan, [1e3]])
    constraints = [
        toppra.constraint.JointVelocityConstraintVarying(vlim),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-a9, a9])),
    ]
    algo = toppra.algorithm.TOPPRA(constraints, path9, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    jt = algo.compute_trajectory(0.0, 0.0)
    assert jt is None or isinstance(jt, toppra.ParametrizeConstAccel)  # the parametrizer asked for above
    if jt is None or not jt.duration > 1e-6:
        raise UnreachableError(f"part {part_index}: no time parameterization within the joint limits exists")
    n = int(np.ceil(jt.duration / dt_s)) + 1
    ts = np.linspace(0.0, jt.duration, n)  # uniform, ≤ dt_s apart, ending exactly at rest
    return ts, jt(ts), jt(ts, 1)


def _deviation_from_polyline(points: FloatArray, polyline: FloatArray) -> float:
    """Largest distance of points (T, 3) from a polyline (S, 3) [m] (point-to-segment, chunked)."""
    a, ab = polyline[:-1], np.diff(polyline, axis=0)
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    worst = 0.0
    for c in range(0, points.shape[0], 256):
        p = points[c : c + 256, None, :]
        u = np.clip(np.einsum("tsj,sj->ts", p - a, ab) / ab2, 0.0, 1.0)
        d = np.linalg.norm(p - (a + u[..., None] * ab), axis=2).min(axis=1)
        worst = max(worst, float(d.max()))
    return worst
