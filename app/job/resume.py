"""The rest of a job after an interruption: a lamp-off approach from where the robot stopped, then the plan."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.geometry import planar_pose, wrap_angle, xy_yaw
from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

APPROACH_VELOCITY_FRACTION = 0.3
"""The approach moves each joint at most this fraction of its velocity limit (a slow, lamp-off move)."""
APPROACH_BASE_M_PER_S = 0.2
APPROACH_BASE_RAD_PER_S = 0.4
SETTLE_S = 1.0
"""Held still at the resume point before the plan continues, so the lagging controller arrives (≈ 3 τ)."""


class Remainder(NamedTuple):
    """The rest of a job, and how its time maps to the plan's."""

    trajectory: JointTrajectory
    """Starts at time 0 with the lamp-off approach and settle, then the plan's samples."""
    lead_in_s: float
    """Duration of the approach and settle [s]: segment time ``lead_in_s`` is plan time ``plan_from_s``."""
    plan_from_s: float
    """Plan time of the first plan sample in the remainder [s]."""


def remainder(
    trajectory: JointTrajectory,
    from_s: float,
    q_now: FloatArray,
    T_world_base_now: FloatArray,
    *,
    velocity_limit: FloatArray,
    dt_s: float = 0.01,
) -> Remainder:
    """The trajectory from plan time ``from_s`` on, led in by a lamp-off approach from the measured state.

    Args:
        trajectory: The job's whole (planned) trajectory.
        from_s: Plan time to continue from [s] (since the trajectory's start).
        q_now: Measured joints where the robot stopped, shape (8,) [m, rad].
        T_world_base_now: Measured base pose, shape (4, 4).
        velocity_limit: Joint velocity limits, shape (8,) [m/s, rad/s].
        dt_s: Sample period of the approach [s].

    Returns:
        The remainder; the plan's samples follow from the first one at or after ``from_s``.
    """
    tr = trajectory
    t = tr.times_s - tr.times_s[0]
    if not 0 <= from_s <= t[-1]:
        raise InputError(f"resume time {from_s:.2f} s is outside the plan's 0…{t[-1]:.2f} s")
    i0 = int(min(np.searchsorted(t, from_s - 1e-9), t.size - 1))
    q0, q1 = np.asarray(q_now, dtype=np.float64).reshape(8), tr.q[i0]
    b0, b1 = np.array(xy_yaw(T_world_base_now)), np.array(xy_yaw(tr.Ts_world_base[i0]))
    b1[2] = b0[2] + wrap_angle(b1[2] - b0[2])
    # A cosine blend's peak velocity is π/2 · distance / duration.
    need = [
        float(np.max(np.abs(q1 - q0) / (APPROACH_VELOCITY_FRACTION * np.asarray(velocity_limit)))),
        float(np.hypot(*(b1[:2] - b0[:2]))) / APPROACH_BASE_M_PER_S,
        abs(float(b1[2] - b0[2])) / APPROACH_BASE_RAD_PER_S,
    ]
    move_s = max(0.5, math.pi / 2 * max(need))
    n_move, n_settle = math.ceil(move_s / dt_s), math.ceil(SETTLE_S / dt_s)
    s = 0.5 * (1 - np.cos(np.pi * np.linspace(0.0, 1.0, n_move + 1)))
    s = np.concatenate([s, np.ones(n_settle)])
    q_app = q0 + s[:, None] * (q1 - q0)
    b_app = b0 + s[:, None] * (b1 - b0)
    z = float(tr.Ts_world_base[i0, 2, 3])
    T_app = np.array([planar_pose(float(x), float(y), float(c), z=z) for x, y, c in b_app])
    n_app = s.size
    t_app = dt_s * np.arange(n_app)
    lead_in_s = float(t_app[-1] + dt_s)
    rest_t = t[i0:] - t[i0] + lead_in_s
    out = JointTrajectory(
        times_s=np.concatenate([t_app, rest_t]).astype(np.float64),
        q=np.concatenate([q_app, tr.q[i0:]]),
        qd=np.concatenate([np.gradient(q_app, dt_s, axis=0), tr.qd[i0:]]),
        Ts_world_base=np.concatenate([T_app, tr.Ts_world_base[i0:]]),
        lamp_on=np.concatenate([np.zeros(n_app, bool), tr.lamp_on[i0:]]),
        lamp_speed_m_per_s=np.concatenate([np.zeros(n_app), tr.lamp_speed_m_per_s[i0:]]),
        part_index=np.concatenate([np.full(n_app, tr.part_index[i0]), tr.part_index[i0:]]),
    )
    return Remainder(trajectory=out, lead_in_s=lead_in_s, plan_from_s=float(t[i0]))
