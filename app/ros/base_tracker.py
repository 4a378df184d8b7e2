"""Closed-loop tracking of a planned base path by a differential drive: Twist (v, ω) from the /odom pose error.

Kanayama et al., "A stable tracking control method for an autonomous mobile robot" (ICRA 1990):
v = v_r·cos e_θ + k_x·e_x, ω = ω_r + v_r·(k_y·e_y + k_θ·sin e_θ), with the error in the robot's frame.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.geometry import wrap_angle, xy_yaw
from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]


class BaseTracker:
    """The planned base path of a trajectory as a reference, and the Twist that follows it."""

    def __init__(
        self,
        trajectory: JointTrajectory,
        *,
        lag_s: float = 0.0,
        max_linear_m_per_s: float = 0.6,
        max_angular_rad_per_s: float = 1.5,
        k_x_per_s: float = 2.0,
        k_y_per_m2: float = 40.0,
        k_theta_per_m: float = 10.0,
        position_tolerance_m: float = 0.02,
        yaw_tolerance_rad: float = 0.03,
    ) -> None:
        """Take the reference from the trajectory's base poses.

        Args:
            trajectory: Its ``Ts_world_base`` is the reference.
            lag_s: Track the reference this late [s]: the job commands every pose τ ahead for the arm's lagging
                controller; the base follows its Twist without that lag, so it takes the poses τ later and
                stays with the arm on the planned path.
            max_linear_m_per_s: Twist limit [m/s].
            max_angular_rad_per_s: Twist limit [rad/s].
            k_x_per_s: Along-track gain [1/s].
            k_y_per_m2: Cross-track gain [1/m²].
            k_theta_per_m: Heading gain [1/m].
            position_tolerance_m: "Settled" distance to the last pose [m].
            yaw_tolerance_rad: "Settled" heading error at the last pose [rad].
        """
        self.t = trajectory.times_s - trajectory.times_s[0]
        Ts = trajectory.Ts_world_base
        self.x, self.y = Ts[:, 0, 3].copy(), Ts[:, 1, 3].copy()
        self.yaw = np.unwrap(np.arctan2(Ts[:, 1, 0], Ts[:, 0, 0]))
        if self.t.size > 1:
            dx, dy = np.gradient(self.x, self.t), np.gradient(self.y, self.t)
            self.v = dx * np.cos(self.yaw) + dy * np.sin(self.yaw)
            self.w = np.gradient(self.yaw, self.t)
        else:
            self.v = self.w = np.zeros(1)
        self.lag_s = float(lag_s)
        self.v_max, self.w_max = float(max_linear_m_per_s), float(max_angular_rad_per_s)
        self.kx, self.ky, self.kth = k_x_per_s, k_y_per_m2, k_theta_per_m
        self.tol_m, self.tol_rad = position_tolerance_m, yaw_tolerance_rad

    def reference(self, t_s: float) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, v, ω) of the reference at time ``t_s`` of the trajectory (held at the ends)."""
        tau = float(np.clip(t_s - self.lag_s, self.t[0], self.t[-1]))
        ip = [float(np.interp(tau, self.t, a)) for a in (self.x, self.y, self.yaw)]
        moving = self.t[0] < t_s - self.lag_s < self.t[-1]
        v = float(np.interp(tau, self.t, self.v)) if moving else 0.0
        w = float(np.interp(tau, self.t, self.w)) if moving else 0.0
        return ip[0], ip[1], ip[2], v, w

    def command(self, t_s: float, T_world_base: FloatArray) -> tuple[float, float]:
        """The Twist (v [m/s], ω [rad/s]) for the measured base pose at trajectory time ``t_s``."""
        xr, yr, yawr, vr, wr = self.reference(t_s)
        x, y, yaw = xy_yaw(T_world_base)
        c, s = math.cos(yaw), math.sin(yaw)
        ex = c * (xr - x) + s * (yr - y)
        ey = -s * (xr - x) + c * (yr - y)
        eth = wrap_angle(yawr - yaw)
        v = vr * math.cos(eth) + self.kx * ex
        w = wr + vr * (self.ky * ey + self.kth * math.sin(eth)) + (2.0 * eth if abs(vr) < 1e-3 else 0.0)
        return float(np.clip(v, -self.v_max, self.v_max)), float(np.clip(w, -self.w_max, self.w_max))

    def settled(self, T_world_base: FloatArray) -> bool:
        """Whether the base is at the reference's last pose (within the tolerances)."""
        x, y, yaw = xy_yaw(T_world_base)
        return (
            math.hypot(self.x[-1] - x, self.y[-1] - y) <= self.tol_m
            and abs(wrap_angle(float(self.yaw[-1]) - yaw)) <= self.tol_rad
        )
