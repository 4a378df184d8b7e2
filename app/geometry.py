"""Rigid-body helpers shared by every layer: planar base poses, roll-pitch-yaw and quaternions.

Conventions: T_a_b (4, 4) maps points of frame b into frame a; quaternions are (w, x, y, z); angles in rad.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


def planar_pose(x_m: float, y_m: float, yaw_rad: float, *, z: float = 0.0) -> FloatArray:
    """T_world_base (4, 4) of a base at (x, y) on the floor, turned by yaw about +z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0, x_m], [s, c, 0.0, y_m], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def xy_yaw(T: npt.ArrayLike) -> tuple[float, float, float]:
    """A planar pose (4, 4) as (x [m], y [m], yaw [rad])."""
    T = np.asarray(T, dtype=np.float64)
    return float(T[0, 3]), float(T[1, 3]), float(math.atan2(T[1, 0], T[0, 0]))


def wrap_angle(a_rad: float) -> float:
    """An angle wrapped into [-π, π) [rad]."""
    return float((a_rad + math.pi) % (2 * math.pi) - math.pi)


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation R = Rz(yaw)·Ry(pitch)·Rx(roll), the URDF / ROS fixed-axis roll-pitch-yaw convention."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def wxyz_from_xyzw(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Reorder (x, y, z, w) quaternion(s) (Pinocchio's, ROS's) into the app's (w, x, y, z). Shape (..., 4)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape[-1] != 4:
        raise InputError(f"a quaternion has 4 components; got shape {q.shape}")
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def rotation_to_wxyz(R: npt.ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) → unit quaternion (w, x, y, z) with w ≥ 0 (Shepperd's method, stable everywhere)."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise InputError(f"a rotation matrix is 3×3; got shape {m.shape}")
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def wxyz_to_rotation(quat_wxyz: npt.ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) → rotation matrix (3, 3) (normalised first)."""
    q = np.asarray(quat_wxyz, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(q))
    if not n > 0 or not math.isfinite(n):
        raise InputError(f"a quaternion must be finite and non-zero; got {q}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
