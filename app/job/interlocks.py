"""UV-C safety interlocks around a job's execution: arming countdown, person in the area, lamp-on limit.

Generic over robot backends: an interruption ends the backend's run at once (``stop()``: lamp off, motion
halted), the dose measured so far is kept, and resuming runs the rest of the plan from the measured state
(``app.job.resume``) after the countdown again. Presence comes from an :class:`AreaMonitor`, fed by any
source: the web app's button, the simulated intrusion below, or a ROS presence topic / base-laser watcher
calling :meth:`AreaMonitor.report` from its own thread.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.job.events import JobEvent
from app.robot.backend import MeasuredState, RobotBackend, RunOutcome, StateCallback
from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

ARMING_DELAY_ENV = "UVBOT_ARMING_DELAY"
"""Overrides the default arming delay [s] (the test suite sets it short)."""
DEFAULT_ARMING_DELAY_S = 10.0
DEFAULT_MAX_LAMP_ON_S = 30 * 60.0


def default_arming_delay_s() -> float:
    """The arming countdown's default [s]: ``$UVBOT_ARMING_DELAY`` or 10 s."""
    text = os.environ.get(ARMING_DELAY_ENV)
    if not text:
        return DEFAULT_ARMING_DELAY_S
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{ARMING_DELAY_ENV}={text!r} is not a number of seconds") from None
    if not value >= 0:
        raise InputError(f"{ARMING_DELAY_ENV} must be ≥ 0 s; got {value}")
    return value


@dataclasses.dataclass(frozen=True, kw_only=True)
class InterlockParams:
    """Settings of the interlocks."""

    arming_delay_s: float = dataclasses.field(default_factory=default_arming_delay_s)
    """Countdown before the lamp may come on, at the start and before each resume [s]."""
    max_lamp_on_s: float = DEFAULT_MAX_LAMP_ON_S
    """Most lamp-on time one job may use [s]; a plan needing more is refused, a run reaching it is stopped."""
    auto_resume: bool = False
    """Resume by itself once the area is clear (the CLI); else wait for :meth:`InterlockGuard.resume`."""
    rewind_s: float = 1.5
    """A resumed job continues this far before where the lamp went off [s] (≈ 5 controller time constants),
    so the restart's lag transient falls on surface that is already dosed, not on a gap."""

    def __post_init__(self) -> None:
        if not self.arming_delay_s >= 0:
            raise InputError(f"arming delay must be ≥ 0 s; got {self.arming_delay_s}")
        if not self.max_lamp_on_s > 0:
            raise InputError(f"maximum lamp-on time must be > 0 s; got {self.max_lamp_on_s}")
        if not self.rewind_s >= 0:
            raise InputError(f"rewind must be ≥ 0 s; got {self.rewind_s}")


PresenceListener = Callable[[str | None], None]
"""listener(cause): a cause when someone entered the area, None when it is clear again."""


class AreaMonitor:
    """Whether a person is in the treated area, as reported by any number of sources (thread-safe)."""

    def __init__(self) -> None:
        """A clear area."""
        self._cond = threading.Condition()
        self._causes: dict[str, str] = {}
        self._listeners: list[PresenceListener] = []

    def report(self, source: str, cause: str | None) -> None:
        """``source`` sees a person (``cause`` in plain words) or, with None, no longer does."""
        with self._cond:
            was = self.cause
            if cause is None:
                self._causes.pop(source, None)
            else:
                self._causes[source] = cause
            now = self.cause
            self._cond.notify_all()
            listeners = list(self._listeners)
        if (was is None) != (now is None):
            for fn in listeners:
                fn(now)

    @property
    def cause(self) -> str | None:
        """Why the area is not clear (None when it is)."""
        return next(iter(self._causes.values()), None)

    def subscribe(self, listener: PresenceListener) -> Callable[[], None]:
        """Call ``listener`` when the area changes between clear and occupied; returns the unsubscribe call."""
        with self._cond:
            self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def wait_clear(self, timeout_s: float) -> bool:
        """Block until the area is clear (True) or the timeout passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._causes, timeout=timeout_s)


class RobotTimeSource(Protocol):
    """A presence source driven by the robot's clock (the simulated intrusion)."""

    def on_robot_time(self, t_s: float, monitor: AreaMonitor) -> None:
        """Called with each measured state's robot time [s] (job time, across resumes)."""
        ...


class SimulatedIntrusion:
    """A person walks into the area at robot time ``at_s`` and leaves ``for_s`` seconds of wall clock later."""

    name = "simulated person"

    def __init__(self, at_s: float, for_s: float = 5.0) -> None:
        """Schedule the intrusion ([s] of robot time; [s] of wall-clock time in the area)."""
        if not at_s >= 0 or not for_s >= 0:
            raise InputError(f"intrusion at {at_s} s for {for_s} s: both must be ≥ 0")
        self.at_s, self.for_s = float(at_s), float(for_s)
        self.fired = False

    def on_robot_time(self, t_s: float, monitor: AreaMonitor) -> None:
        """Enter once at ``at_s``; a timer clears the area later."""
        if self.fired or t_s < self.at_s:
            return
        self.fired = True
        monitor.report(self.name, f"person in the area (simulated, at robot time {t_s:.1f} s)")
        timer = threading.Timer(self.for_s, monitor.report, args=(self.name, None))
        timer.daemon = True
        timer.start()


@dataclasses.dataclass(frozen=True, kw_only=True)
class GuardStatus:
    """What the interlocks are doing now, for the banner of the web app."""

    state: str
    """"idle", "arming", "running", "held" (interrupted, waiting), "done"."""
    countdown_s: float = 0.0
    """Seconds left of the arming countdown (state "arming")."""
    cause: str | None = None
    """Why the job is held (state "held"), or why the countdown waits."""
    lamp_on: bool = False
    """The latest measured lamp state."""
    resumable: bool = False
    """Held, the area is clear and the supervisor may resume."""


class _RecordingBackend:
    """Forwards to the real backend; keeps the run's outcome and when run_job returned (the lamp is off)."""

    def __init__(self, inner: RobotBackend, on_measured: StateCallback) -> None:
        self.inner, self.on_measured = inner, on_measured
        self.name, self.controller_lag_s, self.paced = inner.name, inner.controller_lag_s, inner.paced
        self.outcome: RunOutcome | None = None
        self.returned_at_s = float("nan")

    def run_job(self, trajectory: JointTrajectory, *, on_state: StateCallback) -> RunOutcome:
        def each(state: MeasuredState) -> None:
            self.on_measured(state)  # the interlocks see every measured state, not only the dose's batches
            on_state(state)

        self.outcome = self.inner.run_job(trajectory, on_state=each)
        self.returned_at_s = time.perf_counter()
        return self.outcome

    def stop(self) -> None:
        self.inner.stop()


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Segment:
    """One backend run of a job: the whole plan, or the rest of it after a resume."""

    trajectory: JointTrajectory
    lead_in_s: float
    """The lamp-off approach and settle at its start [s] (0 for the whole plan)."""
    plan_from_s: float
    """Plan time where the plan's samples start in it [s]."""
    offset_s: float
    """Job robot time of its start [s] (the backend's clock restarts at 0 for each run)."""


ExecuteFn = Callable[..., tuple[float, list[str]]]
"""``app.job.execution.execute_robot``: run one trajectory on a backend, streaming lamp samples."""


class InterlockGuard:
    """Runs a plan under the interlocks; one guard per execution."""

    def __init__(
        self,
        params: InterlockParams | None = None,
        *,
        monitor: AreaMonitor | None = None,
        sources: tuple[RobotTimeSource, ...] = (),
    ) -> None:
        """A guard with its settings, the area monitor its sources report to, and robot-time sources."""
        self.params = params or InterlockParams()
        self.monitor = monitor or AreaMonitor()
        self.sources = sources
        self.events: list[JobEvent] = []
        self.lamp_on_s = 0.0
        """Measured lamp-on time of the job so far [s]."""
        self.lamp_off_latencies_s: list[float] = []
        """Per interruption: detection → the backend's run ended with the lamp off [s] (wall clock)."""
        self._status = GuardStatus(state="idle")
        self._lock = threading.Lock()
        self._resume = threading.Event()
        self._trip: tuple[str, str, float, float] | None = None
        """(kind, cause, wall clock [s] of the detection, robot time [s] of the latest measured state then)."""
        self._rec: _RecordingBackend | None = None
        self._last_robot_t = 0.0

    @property
    def status(self) -> GuardStatus:
        """The current status (thread-safe snapshot)."""
        with self._lock:
            st = self._status
        if st.state == "held":
            return dataclasses.replace(st, resumable=self.monitor.cause is None)
        return st

    def _set(self, **fields: Any) -> None:
        with self._lock:
            self._status = dataclasses.replace(self._status, **fields)

    def _event(self, kind: str, detail: str, robot_time_s: float | None = None, **data: Any) -> None:
        self.events.append(JobEvent(kind=kind, detail=detail, robot_time_s=robot_time_s, data=data or None))

    def resume(self) -> None:
        """The supervisor resumes a held job (the countdown runs again before the lamp comes on).

        Raises:
            InputError: the job is not held, or the area is not clear.
        """
        st = self.status
        if st.state != "held":
            raise InputError(f"nothing to resume: the job is {st.state}")
        if self.monitor.cause is not None:
            raise InputError(f"the area is not clear ({self.monitor.cause}): clear it before resuming")
        self._resume.set()

    # ---- the run ------------------------------------------------------------------------------
    def run(
        self,
        plan: Any,
        backend: RobotBackend,
        *,
        stop_event: threading.Event,
        on_samples: Callable[..., None],
        execute: ExecuteFn,
    ) -> tuple[float, list[str]]:
        """Execute ``plan`` on ``backend`` under the interlocks (blocking); returns (robot time [s], notes).

        Raises:
            InputError: the plan needs more lamp-on time than ``max_lamp_on_s``.
            RobotFaultError: the backend faulted (the dose so far is kept by the caller).
        """
        traj: JointTrajectory = plan.robot.trajectory
        self._check_budget(traj)
        seg = _Segment(trajectory=traj, lead_in_s=0.0, plan_from_s=0.0, offset_s=0.0)
        notes: list[str] = []
        last: dict[str, Any] = {"t": None, "on": False, "state": None}

        def on_presence(cause: str | None) -> None:
            if cause is not None:
                self._trip_now("presence", cause)

        unsubscribe = self.monitor.subscribe(on_presence)
        try:
            while True:
                if bool(np.any(seg.trajectory.lamp_on)) and not self._arm(stop_event):
                    self._event("cancelled", "stopped during the arming countdown; the lamp never came on")
                    break
                rec = self._run_segment(plan, seg, backend, stop_event, on_samples, execute, last, notes)
                if not self._after(self.tripped(), rec, stop_event, last, notes):
                    break
                seg = self._next(traj, seg, rec, last)
        finally:
            unsubscribe()
            self._set(state="done", countdown_s=0.0, lamp_on=False)
        return (last["t"] or 0.0), notes

    def _check_budget(self, traj: JointTrajectory) -> None:
        planned_on_s = float(np.sum(np.diff(traj.times_s) * traj.lamp_on[:-1]))
        if planned_on_s > self.params.max_lamp_on_s:
            raise InputError(
                f"the plan needs {planned_on_s / 60:.1f} min of lamp-on time; a job may use at most"
                f" {self.params.max_lamp_on_s / 60:.1f} min: split the surface"
            )

    def _run_segment(
        self,
        plan: Any,
        seg: _Segment,
        backend: RobotBackend,
        stop_event: threading.Event,
        on_samples: Callable[..., None],
        execute: ExecuteFn,
        last: dict[str, Any],
        notes: list[str],
    ) -> _RecordingBackend:
        """Run one segment (the whole plan, or the rest after a resume) until it ends or an interlock trips."""
        first = seg.offset_s == 0
        self._trip = None
        self._resume.clear()
        self._event("start" if first else "resume",
                    "job started" if first else f"resumed from plan time {seg.plan_from_s:.1f} s",
                    robot_time_s=seg.offset_s)  # fmt: skip
        rec = _RecordingBackend(backend, self._watch(seg.offset_s, last))
        self._rec = rec
        self._set(state="running", countdown_s=0.0, cause=None)
        if self.monitor.cause is not None:  # someone walked in between the countdown and the start
            self._trip_now("presence", self.monitor.cause, rec)
        if self.tripped() is not None:
            return rec
        seg_plan = dataclasses.replace(plan, robot=dataclasses.replace(plan.robot, trajectory=seg.trajectory))
        relay = self._relay(on_samples, seg, plan.robot.trajectory.duration_s, last, rec)
        try:
            _, seg_notes = execute(seg_plan, rec, stop_event=stop_event, on_samples=relay)
        except Exception as exc:
            self._event("fault", f"the run stopped on an error: {exc}", robot_time_s=last["t"])
            raise
        notes += [n for n in seg_notes if not n.startswith("stopped after")]
        return rec

    def _after(
        self,
        trip: tuple[str, str, float, float] | None,
        rec: _RecordingBackend,
        stop_event: threading.Event,
        last: dict[str, Any],
        notes: list[str],
    ) -> bool:
        """Record how the segment ended; True when the job resumes (the area is clear, resumed)."""
        if trip is None:
            if stop_event.is_set():
                self._event("stop", "stopped by the supervisor", robot_time_s=last["t"])
                notes.append("stopped by the supervisor; the dose delivered so far is kept")
            else:
                self._event("end", "plan completed", robot_time_s=last["t"])
            return False
        kind, cause, detected_wall_s, detected_robot_s = trip
        latency_s = rec.returned_at_s - detected_wall_s if rec.outcome is not None else 0.0
        self.lamp_off_latencies_s.append(latency_s)
        if kind == "lamp_limit":
            self._event("lamp_limit", cause, robot_time_s=detected_robot_s, lamp_off_latency_s=latency_s)
            notes.append(cause)
            return False
        self._event("interruption", cause, robot_time_s=detected_robot_s, lamp_off_latency_s=latency_s,
                    lamp_on_at_detection=bool(last["on"]))  # fmt: skip
        notes.append(f"interrupted at robot time {detected_robot_s:.1f} s: {cause}; lamp off after"
                     f" {latency_s * 1000:.0f} ms, the dose so far kept")  # fmt: skip
        if self._hold(stop_event, cause):
            return True
        self._event("stop", "stopped by the supervisor while held", robot_time_s=last["t"])
        notes.append("stopped while held after an interruption; the dose delivered so far is kept")
        return False

    def _next(self, traj: JointTrajectory, seg: _Segment, rec: _RecordingBackend, last: dict[str, Any]) -> _Segment:
        """The rest of the plan from the measured state, ``rewind_s`` before where the lamp went off."""
        from app.job.resume import remainder
        from app.robot.fetch import kinematics

        offset_s = (last["t"] if last["t"] is not None else seg.offset_s) + 0.01
        state = last["state"]
        if state is None or state.q is None:  # stopped before the first measurement: start over
            return _Segment(trajectory=traj, lead_in_s=0.0, plan_from_s=0.0, offset_s=offset_s)
        done_s = rec.outcome.completed_fraction * seg.trajectory.duration_s if rec.outcome is not None else 0.0
        stopped_at_s = seg.plan_from_s + max(0.0, done_s - seg.lead_in_s)
        from_s = max(0.0, min(stopped_at_s - self.params.rewind_s, traj.duration_s))
        rest = remainder(traj, from_s, state.q, state.T_world_base, velocity_limit=kinematics().velocity_limit)
        return _Segment(trajectory=rest.trajectory, lead_in_s=rest.lead_in_s, plan_from_s=rest.plan_from_s,
                        offset_s=offset_s)  # fmt: skip

    def _relay(
        self,
        on_samples: Callable[..., None],
        seg: _Segment,
        full_s: float,
        last: dict[str, Any],
        rec: _RecordingBackend,
    ) -> Callable[..., None]:
        """The segment's sample stream on the job's clock, with the lamp-on count and the robot-time sources."""

        def relay(times_s: FloatArray, positions_m: FloatArray, axes: FloatArray, lamp_on: Any, state: Any) -> None:
            t = np.asarray(times_s) + seg.offset_s
            on = np.asarray(lamp_on, dtype=bool)
            prev_t, prev_on = last["t"], last["on"]
            tt = np.concatenate([[prev_t], t]) if prev_t is not None else t
            oo = np.concatenate([[prev_on], on]) if prev_t is not None else on
            self.lamp_on_s += float(np.sum(np.diff(tt) * oo[:-1]))
            t_robot = float(t[-1])
            plan_t = seg.plan_from_s + max(0.0, float(state.robot_time_s) - seg.lead_in_s)
            state = dataclasses.replace(
                state, robot_time_s=t_robot, progress_fraction=min(1.0, plan_t / max(full_s, 1e-9))
            )
            last.update(t=t_robot, on=bool(on[-1]), state=state)
            on_samples(t, positions_m, axes, on, state)
            if self.lamp_on_s >= self.params.max_lamp_on_s and self._trip is None:
                self._trip_now(
                    "lamp_limit",
                    f"lamp-on limit of {self.params.max_lamp_on_s / 60:.1f} min reached; the job was stopped",
                    rec,
                )

        return relay

    def _watch(self, offset_s: float, last: dict[str, Any]) -> StateCallback:
        """Per measured state: the job's robot time, the lamp state, the robot-time sources, a repeated stop."""

        def each(s: MeasuredState) -> None:
            self._last_robot_t = offset_s + s.t_s
            if self._trip is not None and self._rec is not None:  # a stop that came before the run began
                self._rec.stop()
            else:  # once tripped, the lamp has been switched off (stop() is the backend's lamp-off)
                self._set(lamp_on=bool(s.lamp_on))
            for src in self.sources:
                src.on_robot_time(self._last_robot_t, self.monitor)

        return each

    def tripped(self) -> tuple[str, str, float, float] | None:
        """What ended the current segment: (kind, cause, wall clock [s], robot time [s]), or None."""
        with self._lock:
            return self._trip

    def _trip_now(self, kind: str, cause: str, rec: _RecordingBackend | None = None) -> None:
        """Lamp off and motion halted now: end the backend's run (called from any thread)."""
        rec = rec if rec is not None else self._rec
        with self._lock:
            if self._trip is not None or self._status.state != "running" or rec is None:
                return
            self._trip = (kind, cause, time.perf_counter(), self._last_robot_t)
        rec.stop()
        self._set(state="held" if kind == "presence" else "running", cause=cause, lamp_on=False)

    def _arm(self, stop_event: threading.Event) -> bool:
        """The countdown before the lamp may come on (restarted while the area is not clear); False if stopped."""
        delay = self.params.arming_delay_s
        self._event("arming", f"arming countdown {delay:g} s: leave the area")
        deadline = time.monotonic() + delay
        while True:
            if stop_event.is_set():
                return False
            cause = self.monitor.cause
            if cause is not None:
                self._set(state="arming", countdown_s=delay, cause=f"waiting for the area to clear: {cause}")
                self.monitor.wait_clear(0.05)
                deadline = time.monotonic() + delay
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            self._set(state="arming", countdown_s=left, cause=None)
            stop_event.wait(min(0.05, left))

    def _hold(self, stop_event: threading.Event, cause: str) -> bool:
        """Held after an interruption until clear (and resumed unless auto_resume); False if stopped."""
        self._set(state="held", cause=cause, lamp_on=False)
        while not stop_event.is_set():
            if self.monitor.cause is None and (self.params.auto_resume or self._resume.is_set()):
                return True
            stop_event.wait(0.05)
        return False
