"""The simulated Fetch: tracks a joint trajectory with lag and acceleration limits, publishes 100 Hz joint states."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.dose.lamp import Lamp
from app.exceptions import InputError
from app.geometry import planar_pose
from app.lamp_path import LampPath
from app.robot.backend import MeasuredState, RunOutcome, StateCallback
from app.robot.kinematics import FetchKinematics
from app.robot.trajectory import ACCELERATION_LIMITS, JointTrajectory

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimParams:
    """Settings of the simulated robot."""

    rate_hz: float = 100.0
    """Joint-state rate [Hz]."""
    controller_lag_s: float = 0.3
    """First-order lag of the joint position loop [s], fitted to the seed paper's D90 run (its lane ends got
    more dose than the middle as the lagging arm ran up to speed); ``tests/test_execution.py``
    (``test_paper_lane_end_overdose_like_the_measured_run``) compares the executed lane ends with that recording."""
    acceleration_limits: FloatArray = dataclasses.field(default_factory=ACCELERATION_LIMITS.copy)
    """Joint acceleration limits of the actual motion [m/s², rad/s²], shape (8,)."""
    base_acceleration_limits: tuple[float, float, float] = (0.35, 0.35, 0.8)
    """Base acceleration limits (x, y, yaw) [m/s², m/s², rad/s²] (the Fetch's navigation profile); the base's
    pose loop lags like the joints'."""
    base_velocity_limits: tuple[float, float, float] = (1.0, 1.0, 1.5)
    """Base velocity limits (x, y, yaw) [m/s, m/s, rad/s] (the Fetch's navigation profile)."""
    realtime_factor: float | None = None
    """Wall-clock pacing: 1.0 = real time, 10 = ten times faster, None = as fast as possible (headless)."""
    adaptive_speed: bool = False
    """Scale the trajectory's progress by the lamp's current output relative to the planned output."""
    min_progress_rate: float = 0.2
    """Lowest progress rate adaptive speed may use (a dead lamp must not stall the job forever)."""
    lamp_on_until_settled: bool = False
    """Keep a lamp that the trajectory leaves on burning until the joints have settled (a lamp switched by hand,
    as on the seed paper's robot); False switches it off when the command ends, as our lamp node does."""

    def __post_init__(self) -> None:
        acc = np.array(self.acceleration_limits, dtype=np.float64).reshape(-1)
        if acc.shape != (8,) or np.any(~(acc > 0)):
            raise InputError(f"acceleration_limits must be 8 values > 0; got {acc}")
        object.__setattr__(self, "acceleration_limits", acc)
        if not self.rate_hz > 0 or not self.controller_lag_s >= 0:
            raise InputError(
                f"rate_hz must be > 0 and controller_lag_s ≥ 0; got {self.rate_hz}, {self.controller_lag_s}"
            )
        if self.realtime_factor is not None and not self.realtime_factor > 0:
            raise InputError(f"realtime_factor must be > 0 or None; got {self.realtime_factor}")
        if not 0 < self.min_progress_rate <= 1:
            raise InputError(f"min_progress_rate must be in (0, 1]; got {self.min_progress_rate}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExecutionResult:
    """What the simulated robot actually did (all samples up to the end or the e-stop)."""

    times_s: FloatArray
    """Joint-state times since the start, shape (T,) [s] (= time since lamp switch-on, for the decay)."""
    q: FloatArray
    """Actual joint positions, shape (T, 8)."""
    Ts_world_base: FloatArray
    """Actual base poses, shape (T, 4, 4)."""
    lamp_path: LampPath
    """Lamp poses from FK of the actual joint states, world frame, with the lamp state."""
    progress_rate: FloatArray
    """Trajectory progress per unit time (1 = as planned, < 1 slowed by adaptive speed), shape (T,)."""
    stopped: bool
    """True when stop() ended the run early."""
    completed_fraction: float
    """Fraction of the trajectory's duration executed."""


JointStateCallback = Callable[[float, FloatArray, FloatArray, FloatArray, FloatArray, bool], None]
"""on_joint_state(t_s, q (8,), T_world_base (4, 4), lamp_position_m (3,), lamp_axis (3,), lamp_on), world frame."""


class SimulatedFetch:
    """The default backend: a kinematic Fetch with a lagging, acceleration-limited joint controller."""

    name = "sim"
    paced = False

    def __init__(
        self,
        kin: FetchKinematics,
        *,
        params: SimParams | None = None,
        lamp: Lamp | None = None,
        lamp_output: Callable[[float], float] | None = None,
    ) -> None:
        """Create the simulator.

        Args:
            kin: Kinematics (FK of the actual joint states gives the lamp poses).
            params: Simulation settings.
            lamp: The lamp; with adaptive_speed its power_factor(t) (measured decay) sets the progress rate.
            lamp_output: Optional relative lamp output now, e.g. a reference UV sensor reading divided by its
                reading at planning time; overrides the lamp's decay model for adaptive speed.
        """
        self.kin = kin
        self.params = params or SimParams()
        self.lamp = lamp
        self.lamp_output = lamp_output
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: tuple[float, FloatArray] | None = None

    @property
    def controller_lag_s(self) -> float:
        """The simulated joint loop's time constant [s]."""
        return self.params.controller_lag_s

    def stop(self) -> None:
        """E-stop: the running execute() returns at its next step, keeping what was done."""
        self._stop.set()

    def run_job(self, trajectory: JointTrajectory, *, on_state: StateCallback) -> RunOutcome:
        """The backend interface: execute() with every simulated joint state handed on as a measured state."""

        def relay(t: float, q: FloatArray, T_wb: FloatArray, _p: FloatArray, _a: FloatArray, on: bool) -> None:
            on_state(MeasuredState(t_s=t, q=q, T_world_base=T_wb, lamp_on=on))

        res = self.execute(trajectory, on_joint_state=relay)
        notes = []
        if self.params.adaptive_speed:
            notes.append(f"adaptive speed: slowest progress rate {float(res.progress_rate.min()):.3f}")
        return RunOutcome(
            duration_s=float(res.times_s[-1] - res.times_s[0]),
            completed_fraction=res.completed_fraction,
            stopped=res.stopped,
            notes=tuple(notes),
        )

    def latest_joint_state(self) -> tuple[float, FloatArray] | None:
        """The last published (t_s, q (8,)), thread-safe; None before the first."""
        with self._lock:
            return self._latest

    def _output_factor(self, t_s: float) -> float:
        if self.lamp_output is not None:
            return float(self.lamp_output(t_s))
        if self.lamp is not None:
            return float(self.lamp.power_factor(t_s))
        return 1.0

    def execute(
        self, trajectory: JointTrajectory, *, on_joint_state: JointStateCallback | None = None
    ) -> ExecutionResult:
        """Follow the trajectory from its first sample (blocking). Call stop() from another thread to e-stop."""
        prm = self.params
        self._stop.clear()
        dt = 1.0 / prm.rate_hz
        tr = trajectory
        t_ref, q_ref, T_ref = tr.times_s - tr.times_s[0], tr.q, tr.Ts_world_base
        duration = float(t_ref[-1])
        vmax, amax = self.kin.velocity_limit, prm.acceleration_limits
        lag = prm.controller_lag_s
        plan_output = self._output_factor(0.0) if prm.adaptive_speed else 1.0
        n_max = int(np.ceil(duration / (dt * prm.min_progress_rate))) + int(10 * max(lag, dt) / dt) + 2
        ts, qs, Ts, on, rates = [], [], [], [], []
        q, v = q_ref[0].copy(), np.zeros(8)
        # The base's pose (x, y, yaw) follows its reference through the same kind of loop as the joints.
        yaw_ref = np.unwrap(np.arctan2(T_ref[:, 1, 0], T_ref[:, 0, 0]))
        b_ref = np.column_stack([T_ref[:, 0, 3], T_ref[:, 1, 3], yaw_ref])
        b, bv = b_ref[0].copy(), np.zeros(3)
        bvmax, bamax = np.asarray(prm.base_velocity_limits), np.asarray(prm.base_acceleration_limits)
        z_base = float(T_ref[0, 2, 3])
        tau, t = 0.0, 0.0
        wall0 = time.perf_counter()
        stopped = False
        for _k in range(n_max):
            i, w = _segment_at(t_ref, tau)
            target = q_ref[i] + w * (q_ref[i + 1] - q_ref[i])
            b_target = b_ref[i] + w * (b_ref[i + 1] - b_ref[i])
            T_wb = planar_pose(float(b[0]), float(b[1]), float(b[2]), z=z_base)
            # The lamp follows the command: off once it has ended, while the joints still settle (as the ROS lamp
            # node does), unless the lamp is switched by hand (the seed paper's robot).
            lamp_on = bool(tr.lamp_on[i]) and (tau < duration or prm.lamp_on_until_settled)
            ts.append(t)
            qs.append(q.copy())
            Ts.append(T_wb)
            on.append(lamp_on)
            rate = 1.0
            if prm.adaptive_speed:
                rate = float(np.clip(self._output_factor(t) / plan_output, prm.min_progress_rate, 1.0))
            rates.append(rate)
            self._publish(t, q, T_wb, lamp_on, on_joint_state)
            if self._stop.is_set():
                stopped = True
                break
            settled = (
                tau >= duration
                and np.max(np.abs(target - q)) < 1e-4
                and np.max(np.abs(v)) < 1e-3
                and np.max(np.abs(b_target - b)) < 1e-4
                and np.max(np.abs(bv)) < 1e-3
            )
            if settled:
                break
            q, v = _lagged_step(q, v, target, vmax, amax, lag, dt)
            b, bv = _lagged_step(b, bv, b_target, bvmax, bamax, lag, dt)
            tau = min(duration, tau + rate * dt)
            t += dt
            if prm.realtime_factor is not None:
                _wait_for_wall_clock(t / prm.realtime_factor, wall0)
        Q = np.array(qs)
        Ts_arr = np.array(Ts)
        return ExecutionResult(
            times_s=np.array(ts),
            q=Q,
            Ts_world_base=Ts_arr,
            lamp_path=self._lamp_path(ts, Q, Ts_arr, on),
            progress_rate=np.array(rates),
            stopped=stopped,
            completed_fraction=float(min(tau / duration, 1.0)) if duration > 0 else 1.0,
        )

    def _publish(
        self,
        t: float,
        q: FloatArray,
        T_wb: FloatArray,
        lamp_on: bool,
        on_joint_state: JointStateCallback | None,
    ) -> None:
        """Make the joint state the latest one and hand it (with the lamp pose, world frame) to the callback."""
        with self._lock:
            self._latest = (t, q.copy())
        if on_joint_state is not None:
            T_bl = self.kin.fk(q)
            on_joint_state(
                t, q.copy(), T_wb, T_wb[:3, :3] @ T_bl[:3, 3] + T_wb[:3, 3], T_wb[:3, :3] @ T_bl[:3, 2], lamp_on
            )

    def _lamp_path(self, ts: list[float], Q: FloatArray, Ts_arr: FloatArray, on: list[bool]) -> LampPath:
        """The lamp path (world frame) from FK of the actual joint states and base poses."""
        p_b, a_b = self.kin.lamp_poses(Q)
        R = Ts_arr[:, :3, :3]
        p_w = np.einsum("tij,tj->ti", R, p_b) + Ts_arr[:, :3, 3]
        a_w = np.einsum("tij,tj->ti", R, a_b)
        return LampPath(times_s=np.array(ts), positions_m=p_w, axes=a_w, lamp_on=np.array(on))


def _wait_for_wall_clock(wall_s: float, wall0: float) -> None:
    """Sleep until wall_s [s] have passed since the perf_counter() reading wall0 (no wait when already late)."""
    ahead = wall_s - (time.perf_counter() - wall0)
    if ahead > 0:
        time.sleep(ahead)


def _segment_at(t_ref: FloatArray, tau: float) -> tuple[int, float]:
    """The reference segment i (t_ref[i] ≤ tau < t_ref[i + 1], clamped to the ends) and the fraction w along it."""
    i = min(int(np.searchsorted(t_ref, tau, side="right")) - 1, t_ref.size - 2)
    i = max(i, 0)
    w = np.clip((tau - t_ref[i]) / max(t_ref[i + 1] - t_ref[i], 1e-12), 0.0, 1.0)
    return i, w


def _lagged_step(
    x: FloatArray, v: FloatArray, target: FloatArray, vmax: FloatArray, amax: FloatArray, lag: float, dt: float
) -> tuple[FloatArray, FloatArray]:
    """One controller step: velocity command from the position error (first-order lag), then the limits.

    The command is clipped to ±vmax, the change of velocity to ±amax·dt. Returns the new position and velocity.
    """
    v_cmd = (target - x) / lag if lag > 0 else (target - x) / dt
    v_cmd = np.clip(v_cmd, -vmax, vmax)
    v = v + np.clip(v_cmd - v, -amax * dt, amax * dt)
    return x + v * dt, v
