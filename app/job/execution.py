"""Running a plan on a robot backend, with the executed dose accumulated live from the measured motion."""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError, RobotFaultError
from app.job.maps import ExecutionResult, accumulators, maps_from
from app.job.plan import JobPlan
from app.job.scene import Scene
from app.lamp_path import LampPath
from app.robot.backend import MeasuredState, RobotBackend
from app.robot.fetch import kinematics

if TYPE_CHECKING:
    from app.job.interlocks import InterlockGuard
    from app.robot.sim_backend import SimulatedFetch

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
log = logging.getLogger(__name__)


@dataclasses.dataclass
class ExecState:
    """A live snapshot for the UI: progress, the robot's state, the dose so far."""

    progress_fraction: float
    robot_time_s: float
    q: FloatArray | None
    T_world_base: FloatArray | None
    lamp_position_m: FloatArray | None
    finished: bool


class JobExecution:
    """A job running on a robot backend in its own thread; stop() at any time keeps the dose so far."""

    def __init__(
        self,
        plan: JobPlan,
        *,
        time_scale: float = 1.0,
        on_state: Callable[[ExecState], None] | None = None,
        scene: Scene | None = None,
        backend: RobotBackend | None = None,
        interlocks: InterlockGuard | None = None,
    ) -> None:
        """Prepare (not start) an execution of ``plan`` on ``backend`` (default: the simulated Fetch).

        ``time_scale`` > 1 runs the simulator faster than real time (a real robot always runs at ×1).
        ``interlocks``: run under the UV-C interlocks (arming countdown, presence, lamp-on limit); None runs
        the plan straight through (tests, benchmarks).
        """
        self.interlocks = interlocks
        if not time_scale > 0:
            raise InputError(f"time scale must be > 0; got {time_scale}")
        self.plan = plan
        self.backend = backend if backend is not None else simulated_backend(plan, time_scale=time_scale)
        self.time_scale = float(time_scale)
        self.on_state = on_state
        occluder = scene.occluder if scene is not None else None
        pred = plan.predicted
        self.acc_grid, self.acc_surface = accumulators(
            plan.lamp, pred.grid, pred.surface, occluder=occluder, apply_decay=plan.request.lamp_decay, prior=plan.prior
        )
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        # The executed lamp samples so far (world frame), in buffers that grow by doubling.
        self._n = 0
        self._t = np.zeros(1024)
        self._p = np.zeros((1024, 3))
        self._a = np.zeros((1024, 3))
        self._on = np.zeros(1024, dtype=bool)
        self.state = ExecState(0.0, 0.0, None, None, None, False)
        self.result: ExecutionResult | None = None
        self.error: BaseException | None = None

    @property
    def dose_j_per_m2(self) -> FloatArray:
        """The executed dose on the region grid so far [J/m²]."""
        return self.acc_grid.dose_j_per_m2

    def start(self) -> JobExecution:
        """Start the worker thread."""
        self._thread = threading.Thread(target=self._run, name="uvbot-execute", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """E-stop: the robot halts, the dose delivered so far is kept."""
        self._stop.set()
        self.backend.stop()

    def wait(self, timeout_s: float | None = None) -> ExecutionResult | None:
        """Wait for the run to end; its result (None on timeout)."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self.error is not None:
            raise self.error
        return self.result

    def executed_path_so_far(self) -> LampPath | None:
        """The lamp poses of the actual joint states so far (world frame); None before the first."""
        with self._lock:
            n = self._n
            if n == 0:
                return None
            return LampPath(times_s=self._t[:n].copy(), positions_m=self._p[:n].copy(), axes=self._a[:n].copy(),
                            lamp_on=self._on[:n].copy())  # fmt: skip

    def lamp_state_at(self, time_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """Where the lamp actually was at robot time ``time_s`` (the latest pose if later): position, axis, on."""
        with self._lock:
            n = self._n
            if n == 0:
                return np.zeros(3), np.array([0.0, 0.0, -1.0]), False
            t = self._t[:n]
            i = int(np.clip(np.searchsorted(t, time_s, side="right") - 1, 0, n - 1))
            if i == n - 1 or time_s <= t[0]:
                return self._p[i].copy(), self._a[i].copy(), bool(self._on[i]) and time_s <= t[-1]
            w = (time_s - t[i]) / max(t[i + 1] - t[i], 1e-12)
            p = self._p[i] + w * (self._p[i + 1] - self._p[i])
            a = self._a[i] + w * (self._a[i + 1] - self._a[i])
            return p, a / np.linalg.norm(a), bool(self._on[i])

    @property
    def running(self) -> bool:
        """Whether the worker is still running."""
        return self._thread is not None and self._thread.is_alive()

    def _on_samples(
        self, times_s: FloatArray, positions_m: FloatArray, axes: FloatArray, lamp_on: BoolArray, state: ExecState
    ) -> None:
        """Called by the robot side with the lamp poses from the actual joint states (world frame)."""
        self.acc_grid.add_samples(times_s, positions_m, axes, lamp_on)
        if self.acc_surface is not None:
            self.acc_surface.add_samples(times_s, positions_m, axes, lamp_on)
        with self._lock:
            k = len(times_s)
            if self._n + k > self._t.shape[0]:
                size = max(2 * self._t.shape[0], self._n + k)
                self._t, self._p, self._a, self._on = (
                    np.resize(self._t, size), np.resize(self._p, (size, 3)), np.resize(self._a, (size, 3)),
                    np.resize(self._on, size),
                )  # fmt: skip
            sl = slice(self._n, self._n + k)
            self._t[sl], self._p[sl], self._a[sl], self._on[sl] = times_s, positions_m, axes, lamp_on
            self._n += k
            self.state = state
        if self.on_state is not None:
            self.on_state(state)

    def _run(self) -> None:
        try:
            if self.interlocks is not None:
                duration, notes = self.interlocks.run(
                    self.plan, self.backend, stop_event=self._stop, on_samples=self._on_samples, execute=execute_robot
                )
            else:
                duration, notes = execute_robot(
                    self.plan, self.backend, stop_event=self._stop, on_samples=self._on_samples
                )
            self._finish(duration, notes, stopped_early=self._stop.is_set())
        except Exception as exc:  # a fault mid-run: the dose delivered so far is still the run's result
            self.error = exc
            with self._lock:
                duration = float(self._t[self._n - 1] - self._t[0]) if self._n > 1 else 0.0
            try:
                self._finish(duration, [f"the run stopped on an error: {exc}"], stopped_early=True)
            except Exception:  # the first error is the one to report
                log.exception("could not keep the dose of the failed run")
        except BaseException as exc:  # handed to whoever waits; the UI turns it into a notification
            self.error = exc

    def _finish(self, duration_s: float, notes: list[str], *, stopped_early: bool) -> None:
        """Turn what the accumulators hold into the run's result and publish the final state."""
        path = self.executed_path_so_far()
        if path is None:
            path = LampPath(times_s=np.zeros(1), positions_m=np.zeros((1, 3)), axes=np.array([[0.0, 0.0, -1.0]]),
                            lamp_on=np.zeros(1, bool))  # fmt: skip
        executed = maps_from(self.acc_grid, self.acc_surface, self.plan.required_dose_j_per_m2)
        self.result = ExecutionResult(
            executed=executed,
            duration_s=duration_s,
            stopped_early=stopped_early,
            executed_path=path,
            notes=tuple(notes),
        )
        with self._lock:
            self.state = dataclasses.replace(
                self.state, finished=True, progress_fraction=self.state.progress_fraction if stopped_early else 1.0
            )
        if self.on_state is not None:
            self.on_state(self.state)


def execute_job(
    plan: JobPlan,
    *,
    time_scale: float = 1.0,
    on_state: Callable[[ExecState], None] | None = None,
    scene: Scene | None = None,
    backend: RobotBackend | None = None,
    interlocks: InterlockGuard | None = None,
) -> JobExecution:
    """Start executing a plan on a robot backend (default: the simulated Fetch); returns the running execution."""
    return JobExecution(
        plan, time_scale=time_scale, on_state=on_state, scene=scene, backend=backend, interlocks=interlocks
    ).start()


def simulated_backend(plan: JobPlan, *, time_scale: float = 1.0) -> SimulatedFetch:
    """The simulated Fetch for a plan: paced at ``time_scale`` (inf: as fast as possible), lamp decay on request."""
    from app.robot.sim_backend import SimParams, SimulatedFetch

    req = plan.request
    return SimulatedFetch(
        kinematics(),
        params=SimParams(
            realtime_factor=None if math.isinf(time_scale) else time_scale, adaptive_speed=req.adaptive_speed
        ),
        lamp=plan.lamp if (req.lamp_decay or req.adaptive_speed) else None,
    )


def execute_robot(
    plan: JobPlan,
    backend: RobotBackend,
    *,
    stop_event: threading.Event,
    on_samples: Callable[[FloatArray, FloatArray, FloatArray, BoolArray, ExecState], None],
    batch: int = 10,
) -> tuple[float, list[str]]:
    """Run the job's trajectory on a backend; stream the lamp poses of the measured states in batches.

    The lamp poses come from forward kinematics of the *measured* joints and base pose (our URDF), the lamp
    state from the robot's feedback: the same for every backend.

    Returns:
        (executed duration [s], notes).

    Raises:
        RobotFaultError: the backend reported a fault that ended the run (what was measured is kept).
    """
    from app.robot.trajectory import lead

    robot = plan.robot
    if robot is None:
        raise InputError("this plan has no robot motion (planned with use_robot=False): nothing to execute")
    traj = robot.trajectory
    kin = kinematics()
    duration_plan = float(traj.duration_s)
    buf: list[MeasuredState] = []

    def flush() -> None:
        if not buf:
            return
        t = np.array([b.t_s for b in buf])
        Ts = np.array([b.T_world_base for b in buf])
        p_b, a_b = kin.lamp_poses(np.array([b.q for b in buf]))
        p_w = np.einsum("tij,tj->ti", Ts[:, :3, :3], p_b) + Ts[:, :3, 3]
        a_w = np.einsum("tij,tj->ti", Ts[:, :3, :3], a_b)
        last = buf[-1]
        state = ExecState(
            progress_fraction=min(1.0, last.t_s / max(duration_plan, 1e-9)),
            robot_time_s=last.t_s,
            q=last.q,
            T_world_base=last.T_world_base,
            lamp_position_m=p_w[-1],
            finished=False,
        )
        on_samples(t, p_w, a_w, np.array([b.lamp_on for b in buf]), state)
        buf.clear()

    def on_state(s: MeasuredState) -> None:
        if stop_event.is_set():
            backend.stop()
        buf.append(s)
        if len(buf) >= batch + 1:
            flush()

    # The controller lags by τ: command each pose τ ahead (feed-forward) so that the actual motion is the
    # planned one, turn-arounds included; the dose still comes from the motion the robot measured.
    command = lead(traj, backend.controller_lag_s) if plan.request.lag_compensation else traj
    outcome = backend.run_job(command, on_state=on_state)
    flush()
    notes = list(outcome.notes)
    if outcome.stopped:
        notes.append(
            f"stopped after {outcome.completed_fraction * 100:.1f} % of the planned motion; the dose delivered"
            " so far is kept"
        )
    if outcome.fault is not None:
        raise RobotFaultError(outcome.fault)
    return outcome.duration_s, notes
