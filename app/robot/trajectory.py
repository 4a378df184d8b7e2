"""The robot's timed motion: the joint trajectory type, the timing settings, and trajectories derived from one.

A :class:`JointTrajectory` is what a backend executes: joints, base pose and lamp state per sample. The lamp
paths are timed in :mod:`app.robot.lamp_timing`, the lamp-off moves in :mod:`app.robot.transfers`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.geometry import planar_pose
from app.robot.kinematics import PLANNER_JOINTS

FloatArray = npt.NDArray[np.float64]

ACCELERATION_LIMITS = np.array([0.5, 1.5, 1.0, 1.5, 1.5, 1.5, 2.5, 2.5])
"""Joint acceleration limits [m/s², rad/s²] in PLANNER_JOINTS order. The URDF has none; these are the
moderate values of the Fetch's motion-planning configuration (assumed, configurable)."""
ACCELERATION_LIMITS.setflags(write=False)


@dataclasses.dataclass(frozen=True, kw_only=True)
class TimingParams:
    """Settings of the time parameterization."""

    step_m: float = 0.01
    """Spacing of the dense IK samples along the lamp path [m]."""
    sample_dt_s: float = 0.01
    """Sample period of the output trajectory [s] (100 Hz)."""
    velocity_scale: float = 0.95
    """Fraction of the URDF velocity limits that plans may use (margin for tracking)."""
    acceleration_limits: FloatArray = dataclasses.field(default_factory=ACCELERATION_LIMITS.copy)
    """Joint acceleration limits [m/s², rad/s²], shape (8,)."""
    acceleration_scale: float = 0.95
    """Fraction of the acceleration limits that plans may use."""
    jerk_factor_per_s: float = 10.0
    """Jerk limit of joint-space transfers = this × the acceleration limit [1/s]."""
    base_speed_m_per_s: float = 0.5
    """Base driving speed between parts [m/s] (the Fetch's navigation profile allows 1.0)."""
    base_yaw_rate_rad_per_s: float = 1.0
    """Base turning rate between parts [rad/s] (navigation profile: 1.5)."""
    base_accel_m_per_s2: float = 0.35
    """Base acceleration [m/s²]: acc_lim_x of the Fetch's navigation profile (fetch_navigation move_base.yaml)."""
    base_yaw_accel_rad_per_s2: float = 0.8
    """Base angular acceleration [rad/s²]: acc_lim_theta of the same profile."""
    base_reverse_max_m: float = 1.5
    """A lamp-off drive leg this short or shorter is driven backwards when that turns the base less (a slide
    back along the table: no half turn there and back, 8.8 s). The lanes reverse too, a table's length; the
    Fetch's laser faces forwards, so longer legs are driven facing where the base goes [m]. 0: never
    backwards."""
    max_joint_jump_rad: float = 0.25
    """Largest joint change between neighbouring dense IK samples before the path counts as needing a
    reconfiguration (which a lane cannot do) [rad, m]."""
    corner_radius_m: float = 0.03
    """Turn-around corners (between off-surface segments) are rounded with this radius [m]."""

    def __post_init__(self) -> None:
        acc = np.array(self.acceleration_limits, dtype=np.float64).reshape(-1)
        if acc.shape != (len(PLANNER_JOINTS),) or np.any(~(acc > 0)):
            raise InputError(f"acceleration_limits must be 8 values > 0; got {acc}")
        object.__setattr__(self, "acceleration_limits", acc)
        for name in (
            "step_m",
            "sample_dt_s",
            "corner_radius_m",
            "base_speed_m_per_s",
            "base_yaw_rate_rad_per_s",
            "base_accel_m_per_s2",
            "base_yaw_accel_rad_per_s2",
            "jerk_factor_per_s",
        ):
            if not getattr(self, name) > 0:
                raise InputError(f"TimingParams.{name} = {getattr(self, name)}; must be > 0")
        if not self.base_reverse_max_m >= 0:
            raise InputError(f"TimingParams.base_reverse_max_m = {self.base_reverse_max_m}; must be ≥ 0")
        for name in ("velocity_scale", "acceleration_scale"):
            if not 0 < getattr(self, name) <= 1:
                raise InputError(f"TimingParams.{name} = {getattr(self, name)}; must be in (0, 1]")


@dataclasses.dataclass(frozen=True, kw_only=True)
class JointTrajectory:
    """A timed joint trajectory of the planner's joints, with the base pose and lamp state per sample."""

    times_s: FloatArray
    """Sample times, increasing, shape (T,) [s]."""
    q: FloatArray
    """Joint positions in PLANNER_JOINTS order, shape (T, 8) [m, rad]."""
    qd: FloatArray
    """Joint velocities, shape (T, 8) [m/s, rad/s]."""
    Ts_world_base: FloatArray
    """Base pose per sample, shape (T, 4, 4) (constant within a part, moving between parts)."""
    lamp_on: npt.NDArray[np.bool_]
    """Lamp emits over [t_k, t_k+1), shape (T,)."""
    lamp_speed_m_per_s: FloatArray
    """Planned lamp speed along its path, shape (T,) [m/s] (0 where the lamp is off)."""
    part_index: npt.NDArray[np.int64]
    """Which base part each sample belongs to (−1 while the base drives), shape (T,)."""

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64)
        n = t.shape[0]
        if self.q.shape != (n, 8) or self.qd.shape != (n, 8) or self.Ts_world_base.shape != (n, 4, 4):
            raise InputError(
                f"trajectory arrays disagree: {n} times, q {self.q.shape}, qd {self.qd.shape},"
                f" Ts_world_base {self.Ts_world_base.shape}"
            )
        if n > 1 and np.any(np.diff(t) <= 0):
            raise InputError("trajectory times must increase strictly")
        for name in ("times_s", "q", "qd", "Ts_world_base", "lamp_on", "lamp_speed_m_per_s", "part_index"):
            getattr(self, name).setflags(write=False)

    @property
    def duration_s(self) -> float:
        """Duration [s]."""
        return float(self.times_s[-1] - self.times_s[0])

    def samples(self, start: int, stop: int | None = None) -> JointTrajectory:
        """Samples start … stop − 1 (times unchanged)."""
        sl = slice(start, stop)
        return JointTrajectory(
            times_s=self.times_s[sl], q=self.q[sl], qd=self.qd[sl], Ts_world_base=self.Ts_world_base[sl],
            lamp_on=self.lamp_on[sl], lamp_speed_m_per_s=self.lamp_speed_m_per_s[sl], part_index=self.part_index[sl],
        )  # fmt: skip

    @staticmethod
    def concatenate(trajs: list[JointTrajectory]) -> JointTrajectory:
        """Join trajectories in order, shifting each to start one sample period after the previous ends."""
        if not trajs:
            raise InputError("no trajectories to concatenate")
        out_t, t0 = [], 0.0
        for k, tr in enumerate(trajs):
            dt = float(np.median(np.diff(tr.times_s))) if tr.times_s.size > 1 else 0.01
            shift = (t0 + (dt if k else 0.0)) - tr.times_s[0]
            out_t.append(tr.times_s + shift)
            t0 = float(out_t[-1][-1])
        return JointTrajectory(
            times_s=np.concatenate(out_t),
            q=np.concatenate([t.q for t in trajs]),
            qd=np.concatenate([t.qd for t in trajs]),
            Ts_world_base=np.concatenate([t.Ts_world_base for t in trajs]),
            lamp_on=np.concatenate([t.lamp_on for t in trajs]),
            lamp_speed_m_per_s=np.concatenate([t.lamp_speed_m_per_s for t in trajs]),
            part_index=np.concatenate([t.part_index for t in trajs]),
        )


def hold(
    q: npt.ArrayLike, T_world_base: FloatArray, duration_s: float, *, part_index: int, dt_s: float = 0.01
) -> JointTrajectory:
    """A joint trajectory that stands still at q for duration_s, lamp off."""
    n = round(duration_s / dt_s) + 1
    return JointTrajectory(
        times_s=np.linspace(0.0, duration_s, n),
        q=np.tile(np.asarray(q, float), (n, 1)),
        qd=np.zeros((n, 8)),
        Ts_world_base=np.broadcast_to(T_world_base, (n, 4, 4)).copy(),
        lamp_on=np.zeros(n, dtype=bool),
        lamp_speed_m_per_s=np.zeros(n),
        part_index=np.full(n, part_index, dtype=np.int64),
    )


def lead(trajectory: JointTrajectory, lead_s: float) -> JointTrajectory:
    """The command that makes a controller lagging by ``lead_s`` follow ``trajectory``.

    Joints and base pose are taken ``lead_s`` ahead (held at the end); times and lamp switching are
    unchanged. A first-order position loop with time constant τ follows a ramp exactly τ late, so commanding
    the pose τ ahead puts the lamp where the plan has it instead of cutting turn-arounds short.
    """
    if lead_s < 0:
        raise InputError(f"lead must be ≥ 0 s; got {lead_s}")
    tr = trajectory
    if lead_s == 0 or tr.times_s.size < 2:
        return tr
    t = tr.times_s
    t_ahead = np.minimum(t + lead_s, t[-1])

    def ahead(a: FloatArray) -> FloatArray:
        return np.column_stack([np.interp(t_ahead, t, a[:, k]) for k in range(a.shape[1])])

    yaw = np.unwrap(np.arctan2(tr.Ts_world_base[:, 1, 0], tr.Ts_world_base[:, 0, 0]))
    xyz = ahead(np.column_stack([tr.Ts_world_base[:, 0, 3], tr.Ts_world_base[:, 1, 3], yaw]))
    z = float(tr.Ts_world_base[0, 2, 3])
    Ts = np.array([planar_pose(float(x), float(y), float(c), z=z) for x, y, c in xyz])
    return dataclasses.replace(tr, q=ahead(tr.q), qd=ahead(tr.qd), Ts_world_base=Ts)
