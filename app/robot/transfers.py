"""Lamp-off moves: jerk-limited joint-space transfers (ruckig) and the base's drives between poses."""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
from ruckig import InputParameter, Result, Ruckig, Trajectory

from app.exceptions import InputError
from app.geometry import planar_pose, wrap_angle, xy_yaw
from app.robot.trajectory import JointTrajectory, TimingParams

FloatArray = npt.NDArray[np.float64]


def transfer(
    q_from: npt.ArrayLike,
    q_to: npt.ArrayLike,
    T_world_base: FloatArray,
    *,
    velocity_limit: FloatArray,
    params: TimingParams | None = None,
    part_index: int = 0,
) -> JointTrajectory:
    """A jerk-limited joint-space move from rest to rest (ruckig), lamp off, base standing still."""
    prm = params or TimingParams()
    a, b = np.asarray(q_from, np.float64).reshape(8), np.asarray(q_to, np.float64).reshape(8)
    otg = Ruckig(8)
    inp = InputParameter(8)
    inp.current_position, inp.target_position = a.tolist(), b.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * 8
    inp.target_velocity = inp.target_acceleration = [0.0] * 8
    acc = prm.acceleration_limits * prm.acceleration_scale
    inp.max_velocity = (np.asarray(velocity_limit) * prm.velocity_scale).tolist()
    inp.max_acceleration = acc.tolist()
    inp.max_jerk = (acc * prm.jerk_factor_per_s).tolist()
    traj = Trajectory(8)
    if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise InputError(f"ruckig could not plan a transfer from {a} to {b}")
    n = max(2, int(np.ceil(traj.duration / prm.sample_dt_s)) + 1)
    ts = np.linspace(0.0, max(traj.duration, prm.sample_dt_s), n)
    states = [traj.at_time(float(t)) for t in ts]
    q = np.array([s[0] for s in states])
    qd = np.array([s[1] for s in states])
    return JointTrajectory(
        times_s=ts,
        q=q,
        qd=qd,
        Ts_world_base=np.broadcast_to(np.asarray(T_world_base, float), (n, 4, 4)).copy(),
        lamp_on=np.zeros(n, dtype=bool),
        lamp_speed_m_per_s=np.zeros(n),
        part_index=np.full(n, part_index),
    )


def _trapezoid_s(distance: float, v_max: float, a_max: float, dt: float) -> FloatArray:
    """Samples of s(t), 0 → distance, at rest at both ends, |v| ≤ v_max, |a| ≤ a_max, every dt."""
    if distance <= 1e-12:
        return np.zeros(1)
    v_peak = min(v_max, math.sqrt(distance * a_max))
    t_acc = v_peak / a_max
    t_flat = max(0.0, (distance - v_peak * t_acc) / v_peak)
    total = 2 * t_acc + t_flat
    t = np.append(np.arange(0.0, total, dt), total)
    s = np.where(
        t < t_acc,
        0.5 * a_max * t**2,
        np.where(
            t < t_acc + t_flat,
            0.5 * a_max * t_acc**2 + v_peak * (t - t_acc),
            distance - 0.5 * a_max * np.maximum(total - t, 0.0) ** 2,
        ),
    )
    return np.clip(s, 0.0, distance)


def _heading(a: FloatArray, b: FloatArray) -> float:
    """The direction from a to b in the floor plane [rad]."""
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def base_drive(
    q: npt.ArrayLike,
    T_world_from: FloatArray,
    T_world_to: FloatArray,
    *,
    via_xy_m: npt.ArrayLike | None = None,
    params: TimingParams | None = None,
) -> JointTrajectory:
    """The base drives from one pose to the next, arm still, lamp off.

    A differential drive's turn on the spot, straight leg, turn ... through the ``via_xy_m`` points, then a
    turn to the final heading. A leg up to ``params.base_reverse_max_m`` long is driven backwards when facing
    away from it needs less turning (before the leg, and after it to the next leg's or the final heading).
    Every turn and leg starts and ends at rest within the base's speed and acceleration limits (trapezoidal
    profiles).
    """
    prm = params or TimingParams()
    x0, y0, yaw0 = xy_yaw(T_world_from)
    x1, y1, yaw1 = xy_yaw(T_world_to)
    z = float(np.asarray(T_world_from)[2, 3])
    pts = [np.array([x0, y0])]
    if via_xy_m is not None:
        pts += [np.asarray(p, float).reshape(2) for p in np.asarray(via_xy_m, float).reshape(-1, 2)]
    pts.append(np.array([x1, y1]))
    dt = prm.sample_dt_s
    poses: list[tuple[float, float, float]] = [(x0, y0, yaw0)]

    def turn_to(yaw_target: float) -> None:
        x, y, yaw = poses[-1]
        d = wrap_angle(yaw_target - yaw)
        for s in _trapezoid_s(abs(d), prm.base_yaw_rate_rad_per_s, prm.base_yaw_accel_rad_per_s2, dt)[1:]:
            poses.append((x, y, yaw + math.copysign(s, d)))

    legs = [(a, b) for a, b in itertools.pairwise(pts) if float(np.linalg.norm(b - a)) >= 1e-6]
    for i, (a, b) in enumerate(legs):
        dist = float(np.linalg.norm(b - a))
        heading = _heading(a, b)
        if dist <= prm.base_reverse_max_m:
            # Turning into the leg plus out of it: to the final heading, or to the next leg either way round.
            ends = [yaw1]
            if i + 1 < len(legs):
                nxt = legs[i + 1]
                ends = [_heading(*nxt)]
                if float(np.linalg.norm(nxt[1] - nxt[0])) <= prm.base_reverse_max_m:
                    ends.append(ends[0] + math.pi)

            def turning(h: float, before: float = poses[-1][2], ends: list[float] = ends) -> float:
                return abs(wrap_angle(h - before)) + min(abs(wrap_angle(e - h)) for e in ends)

            if turning(heading + math.pi) < turning(heading) - 1e-9:
                heading = wrap_angle(heading + math.pi)
        turn_to(heading)
        yaw = poses[-1][2]
        for s in _trapezoid_s(dist, prm.base_speed_m_per_s, prm.base_accel_m_per_s2, dt)[1:]:
            p = a + (b - a) * (s / dist)
            poses.append((float(p[0]), float(p[1]), yaw))
    turn_to(yaw1)
    if len(poses) == 1:
        poses.append(poses[0])
    n = len(poses)
    Ts = np.array([planar_pose(x, y, yaw, z=z) for x, y, yaw in poses])
    Ts[-1] = planar_pose(x1, y1, yaw1, z=z)
    qq = np.broadcast_to(np.asarray(q, float).reshape(8), (n, 8)).copy()
    return JointTrajectory(
        times_s=np.arange(n, dtype=np.float64) * dt,
        q=qq,
        qd=np.zeros((n, 8)),
        Ts_world_base=Ts,
        lamp_on=np.zeros(n, bool),
        lamp_speed_m_per_s=np.zeros(n),
        part_index=np.full(n, -1),
    )


def u_turn(
    q_from: npt.ArrayLike,
    q_to: npt.ArrayLike,
    T_world_from: FloatArray,
    T_world_to: FloatArray,
    *,
    velocity_limit: FloatArray,
    beyond_m: float = 0.0,
    params: TimingParams | None = None,
) -> JointTrajectory | None:
    """Round the end of a table: forward, a half circle, forward again, while the arm moves from q_from to q_to.

    For a sweep's change of side: the second pose faces the opposite way, beside the first (the table between
    them). The base drives ahead ``beyond_m`` past the farther of the two poses, turns on a half circle whose
    diameter is the poses' sideways distance (one continuous drive forward, no turn on the spot), and arrives at
    the second pose; each of the three legs runs from rest to rest in the base's limits (on the circle its
    yaw rate and yaw acceleration too). The arm moves at once, jerk-limited (ruckig), and finishes its move
    standing if it is slower than the drive. Lamp off throughout.

    Returns:
        The motion, or None when the two poses are not such a pair (headings not opposite within 1°, or the
        second pose not beside the first).
    """
    prm = params or TimingParams()
    x0, y0, yaw0 = xy_yaw(T_world_from)
    x1, y1, yaw1 = xy_yaw(T_world_to)
    if abs(wrap_angle(yaw1 - yaw0 - math.pi)) > math.radians(1.0):
        return None
    h = np.array([math.cos(yaw0), math.sin(yaw0)])
    left = np.array([-h[1], h[0]])
    d = np.array([x1 - x0, y1 - y0])
    ahead, side = float(d @ h), float(d @ left)
    radius = abs(side) / 2
    if radius < 0.05:
        return None
    turn = math.copysign(1.0, side)  # +1: the circle turns left
    f = max(ahead, 0.0) + max(beyond_m, 0.0)  # first leg; the last one is f − ahead, both forward
    dt = prm.sample_dt_s
    p0 = np.array([x0, y0])
    poses: list[tuple[float, float, float]] = [(x0, y0, yaw0)]
    for s in _trapezoid_s(f, prm.base_speed_m_per_s, prm.base_accel_m_per_s2, dt)[1:]:
        p = p0 + s * h
        poses.append((float(p[0]), float(p[1]), yaw0))
    c = p0 + f * h + radius * turn * left  # the circle's centre
    v_arc = min(prm.base_speed_m_per_s, prm.base_yaw_rate_rad_per_s * radius)
    a_arc = min(prm.base_accel_m_per_s2, prm.base_yaw_accel_rad_per_s2 * radius)
    for s in _trapezoid_s(math.pi * radius, v_arc, a_arc, dt)[1:]:
        phi = s / radius
        r = -turn * left * math.cos(phi) + h * math.sin(phi)  # from the centre, starting at −turn·left
        p = c + radius * r
        poses.append((float(p[0]), float(p[1]), yaw0 + turn * phi))
    p_end = c + radius * turn * left
    for s in _trapezoid_s(f - ahead, prm.base_speed_m_per_s, prm.base_accel_m_per_s2, dt)[1:]:
        p = p_end - s * h
        poses.append((float(p[0]), float(p[1]), yaw0 + turn * math.pi))
    n = len(poses)
    z = float(np.asarray(T_world_from)[2, 3])
    Ts = np.array([planar_pose(x, y, yaw, z=z) for x, y, yaw in poses])
    Ts[-1] = planar_pose(x1, y1, yaw1, z=z)
    times = np.arange(n, dtype=np.float64) * dt
    arm = transfer(q_from, q_to, np.eye(4), velocity_limit=velocity_limit, params=prm)
    q = np.column_stack([np.interp(times, arm.times_s, arm.q[:, j]) for j in range(8)])
    qd = np.column_stack([np.interp(times, arm.times_s, arm.qd[:, j], right=0.0) for j in range(8)])
    if arm.duration_s > times[-1]:  # the arm is slower than the drive: the rest of its move, base standing
        rest = arm.times_s > times[-1]
        times = np.concatenate([times, arm.times_s[rest]])
        q, qd = np.vstack([q, arm.q[rest]]), np.vstack([qd, arm.qd[rest]])
        Ts = np.concatenate([Ts, np.broadcast_to(Ts[-1], (int(rest.sum()), 4, 4))])
        n = times.size
    return JointTrajectory(
        times_s=times,
        q=q,
        qd=qd,
        Ts_world_base=Ts,
        lamp_on=np.zeros(n, bool),
        lamp_speed_m_per_s=np.zeros(n),
        part_index=np.full(n, -1),
    )
