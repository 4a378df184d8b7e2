"""The one state object of the web app: corners, settings, plan, execution and verdict behind one lock.

Phases: idle → planned → executing → done → approved / rejected. Execution runs in its own worker
thread; a ticker thread publishes the live state (dose so far, robot joints, progress) at a fixed rate.
Views subscribe to topics and render from the session, so every tab shows the same thing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app import job
from app.dose.pathogens import SEED_K_M2_PER_J, SEED_PATHOGEN, dose_for_reduction, pathogen_library
from app.exceptions import InputError
from app.history.station import Station
from app.job.interlocks import AreaMonitor, InterlockGuard, InterlockParams
from app.lamp_path import LampPath
from app.planning.coverage import CoverageParams, SpeedRule
from app.ui.ahead import PlanAhead, PreviewAhead, request_key

FloatArray = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

SPEED_CHOICES = (1.0, 5.0, 20.0)
"""The simulated robot's speed-ups a supervisor may pick to watch a job (a real robot always runs at ×1)."""


class Phase(str, enum.Enum):
    """Where the supervisor is in the flow."""

    IDLE = "idle"
    PLANNED = "planned"
    EXECUTING = "executing"
    DONE = "done"
    APPROVED = "approved"
    REJECTED = "rejected"


PLANNING_TEXT = "Planning the lanes, the base and the arm, and the predicted dose…"
PLANNING_COLD_TEXT = (
    " The first plan on this scan builds its shadow model from the depth frames first: about a minute (once per scan)."
)


class Topic(str, enum.Enum):
    """What changed, so a view redraws only its part."""

    CORNERS = "corners"
    SETTINGS = "settings"
    PHASE = "phase"
    PLAN = "plan"
    PREVIEW = "preview"
    """The lanes over the region, shown at once while the full plan (base, arm, dose) is computed."""
    LIVE = "live"
    """Published by the ticker while executing (and once after): dose so far, joints, progress."""
    RESULT = "result"
    ERROR = "error"
    """A failure outside any callback (the execution worker); ``Session.last_error`` says what."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobSettings:
    """The menu's values."""

    pathogen: str = SEED_PATHOGEN
    k_m2_per_j: float = SEED_K_M2_PER_J
    """Rate constant [m²/J] (from the pathogen, or moved with the slider)."""
    reduction_percent: float = 99.9
    lamp: str = job.JobRequest.lamp
    height_m: float = job.JobRequest.height_m
    """Lamp face above the surface [m]."""
    speed_rule: SpeedRule = job.JobRequest.speed_rule
    shadow_passes: bool = job.JobRequest.shadow_passes
    """Plan tilted passes for what the lanes leave in shadow (slower to plan and to run)."""

    @property
    def required_dose_j_per_m2(self) -> float:
        """D_req [J/m²] from the core's formula."""
        return dose_for_reduction(self.k_m2_per_j, self.reduction_percent)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Decision:
    """The supervisor's verdict on a run."""

    verdict: str
    """"approved", "rejected" or "approved despite FAIL" (``app.history.decision``)."""
    timestamp: str
    """ISO 8601, UTC."""
    report_dir: Path


def base_xy_yaw(T_world_base: FloatArray) -> tuple[float, float, float]:
    """A planar base pose (4, 4) as the request's (x [m], y [m], yaw [rad])."""
    return (
        float(T_world_base[0, 3]),
        float(T_world_base[1, 3]),
        float(np.arctan2(T_world_base[1, 0], T_world_base[0, 0])),
    )


class Session:
    """Shared state of every tab, guarded by one lock; callbacks call its methods, views subscribe to it."""

    def __init__(
        self,
        scene: Any,
        *,
        report_root: Path,
        time_scale: float = 1.0,
        live_rate_hz: float = 10.0,
        history: Any = None,
    ) -> None:
        """Create an idle session on a loaded scene.

        Args:
            scene: The result of ``app.job.load_scene``.
            report_root: Approved/rejected runs are written under this folder.
            history: The job history (``app.history.JobHistory``) runs and decisions go into (None: none).
            time_scale: Execution speed-up (1 = real time).
            live_rate_hz: Rate of the live updates (heat map, robot, progress) while executing [Hz].
        """
        if not live_rate_hz > 0:
            raise InputError(f"live update rate must be > 0 Hz; got {live_rate_hz}")
        self.scene = scene
        self.report_root = Path(report_root)
        self.station = Station(history, self.report_root)
        self.surface = ""
        """The supervisor's name for the surface (history, certificate)."""
        self.interlock_params = InterlockParams()
        self.area = AreaMonitor()
        """Presence in the treated area; the web app's button and a ROS presence topic report to it."""
        self.run_report: dict[str, Any] | None = None
        self.job_id: int | None = None
        """The finished run's job in the history."""
        self.time_scale = float(time_scale)
        self.paced = False
        """True when the robot runs in real time whatever is asked (a real robot, ``RobotBackend.paced``)."""
        self.backend: Any = None
        """The robot runs go to (None: a simulated Fetch per run); `serve --robot ws://...` puts a Fetch on ROS."""
        self.live_period_s = 1.0 / live_rate_hz
        self._lock = threading.RLock()
        self._listeners: list[Callable[[Topic], None]] = []
        self.phase = Phase.IDLE
        self.corners: list[FloatArray] = []
        self.settings = JobSettings()
        self.base_pose: FloatArray | None = None
        self.plan: job.JobPlan | None = None
        self.preview: LampPath | None = None
        self.planning = ""
        """While a "Plan path" click waits for its plan: what the page says of it (else empty)."""
        self.execution: job.JobExecution | None = None
        self.result: job.ExecutionResult | None = None
        self.decision: Decision | None = None
        self.last_error: BaseException | None = None
        self.executed_between_s: tuple[float, float] | None = None
        """(start, end) of the last execution on the monotonic clock [s] (end = nan while it runs)."""
        self.live_pushes = 0
        self._previews = PreviewAhead(lambda request: job.preview_path(scene, request))
        self._plans: PlanAhead[job.JobPlan] = PlanAhead(lambda request: job.plan_job(scene, request))
        self._stop_ticker = threading.Event()
        self._ticker = threading.Thread(target=self._tick_loop, name="uvbot-live", daemon=True)
        self._ticker.start()

    # ---- subscription -------------------------------------------------------------------------
    def subscribe(self, listener: Callable[[Topic], None]) -> None:
        """Call ``listener(topic)`` after every change (outside the lock)."""
        self._listeners.append(listener)

    def _publish(self, *topics: Topic) -> None:
        for topic in topics:
            for fn in list(self._listeners):
                try:
                    fn(topic)
                except Exception:
                    log.exception("view failed to render %s", topic.value)

    def close(self) -> None:
        """Stop a running execution and the ticker."""
        self.stop()
        self._stop_ticker.set()
        self._ticker.join(timeout=2.0)
        self._previews.close()
        self._plans.close()

    # ---- corners and settings -----------------------------------------------------------------
    def set_corners(self, corners_world_m: npt.ArrayLike) -> None:
        """Replace all corners (shape (P, 3) [m]); forgets a plan made for other corners."""
        c = np.asarray(corners_world_m, dtype=np.float64).reshape(-1, 3)
        with self._lock:
            self._require_editable()
            self.corners = [p.copy() for p in c]
            self._forget_plan()
        self._publish(Topic.CORNERS, Topic.PHASE)
        self._look_ahead()

    def add_corner(self, p_world_m: npt.ArrayLike) -> None:
        """Append a corner (3,) [m]."""
        with self._lock:
            self._require_editable()
            self.corners.append(np.asarray(p_world_m, dtype=np.float64).reshape(3).copy())
            self._forget_plan()
        self._publish(Topic.CORNERS, Topic.PHASE)
        self._look_ahead()

    def move_corner(self, index: int, p_world_m: npt.ArrayLike) -> None:
        """Move corner ``index`` to a new position (3,) [m]."""
        with self._lock:
            self._require_editable()
            if not 0 <= index < len(self.corners):
                raise InputError(f"corner {index + 1} does not exist; there are {len(self.corners)}")
            self.corners[index] = np.asarray(p_world_m, dtype=np.float64).reshape(3).copy()
            self._forget_plan()
        self._publish(Topic.CORNERS, Topic.PHASE)
        self._look_ahead()

    def remove_corner(self, index: int | None = None) -> None:
        """Remove corner ``index`` (the last one when None)."""
        with self._lock:
            self._require_editable()
            if not self.corners:
                raise InputError("there are no corners to remove")
            i = len(self.corners) - 1 if index is None else index
            if not 0 <= i < len(self.corners):
                raise InputError(f"corner {i + 1} does not exist; there are {len(self.corners)}")
            self.corners.pop(i)
            self._forget_plan()
        self._publish(Topic.CORNERS, Topic.PHASE)
        self._look_ahead()

    def update_settings(self, **changes: Any) -> None:
        """Change menu values (fields of JobSettings); a plan made with the old values is dropped."""
        with self._lock:
            new = dataclasses.replace(self.settings, **changes)
            _ = new.required_dose_j_per_m2  # validates k and the reduction
            CoverageParams(height_m=new.height_m, speed_rule=new.speed_rule)  # the height (finite, in range), the rule
            if new == self.settings:
                return
            self.settings = new
            if self.phase == Phase.PLANNED:
                self._forget_plan()
        self._publish(Topic.SETTINGS, Topic.PHASE)
        self._look_ahead()

    def set_base_pose(self, T_world_base: npt.ArrayLike | None) -> None:
        """Fix the base pose the plan must use (4, 4), or None to let the planner choose."""
        with self._lock:
            self._require_editable()
            self.base_pose = None if T_world_base is None else np.asarray(T_world_base, dtype=np.float64).copy()
            self._forget_plan()
        self._publish(Topic.PHASE)
        self._look_ahead()

    def set_time_scale(self, time_scale: float) -> None:
        """Run the next execution ``time_scale`` times faster than real time (one of SPEED_CHOICES).

        Only the simulated robot's clock changes: it samples the same motion, so the executed dose is the
        same at every speed. A paced (real) robot runs at ×1 whatever is chosen.
        """
        scale = float(time_scale)
        if scale not in SPEED_CHOICES:
            offered = ", ".join(f"×{c:g}" for c in SPEED_CHOICES)
            raise InputError(f"speed ×{scale:g} not offered: choose one of {offered}")
        with self._lock:
            self._require_editable()
            if self.paced and scale != 1.0:
                raise InputError("a real robot runs at ×1 only: the speed choice is for the simulated robot")
            self.time_scale = scale
        self._publish(Topic.SETTINGS)

    def _require_editable(self) -> None:
        if self.phase == Phase.EXECUTING:
            raise InputError("the robot is executing: stop it before changing the job")

    def preview_ready(self) -> bool:
        """Whether the lanes' preview of the current corners and settings is already computed."""
        with self._lock:
            try:
                request = self.request()
            except Exception:  # no valid request: nothing can be ready
                return False
        return self._previews.ready(request)

    def plan_ready(self) -> bool:
        """Whether the full plan of the current corners and settings is already made (a click only draws it)."""
        with self._lock:
            try:
                request = self.request()
            except Exception:  # no valid request: nothing can be ready
                return False
        return self._plans.ready(request)

    def _look_ahead(self) -> None:
        """Have the preview and the plan of the current corners and settings made before the click.

        With no valid request (fewer than 3 corners, a bad setting) or while executing, no plan is made ahead,
        and one in flight stops: its request is not the supervisor's any more.
        """
        with self._lock:
            request = None
            if len(self.corners) >= 3 and self.phase != Phase.EXECUTING:
                with contextlib.suppress(Exception):  # the click reports a bad request
                    request = self.request()
        if request is None:
            self._plans.cancel()
            return
        self._previews.want(request)
        self._plans.want(request)

    def _forget_plan(self) -> None:
        if self.phase in (Phase.PLANNED, Phase.DONE, Phase.APPROVED, Phase.REJECTED):
            self.plan = self.result = self.decision = None
            self.execution = None
            self.phase = Phase.IDLE

    # ---- plan / execute / stop ----------------------------------------------------------------
    def request(self) -> job.JobRequest:
        """The core's job request for the current corners and settings (the pathogen's name while k is its own)."""
        s = self.settings
        named = pathogen_library().get(s.pathogen)
        use_name = named is not None and named.k_m2_per_j == s.k_m2_per_j
        base = None if self.base_pose is None else base_xy_yaw(self.base_pose)
        return job.JobRequest(
            corners_world_m=np.asarray(self.corners).reshape(-1, 3),
            pathogen=s.pathogen if use_name else None,
            k_m2_per_j=None if use_name else s.k_m2_per_j,
            reduction_percent=s.reduction_percent,
            lamp=s.lamp,
            height_m=s.height_m,
            speed_rule=s.speed_rule,
            shadow_passes=s.shadow_passes,
            base_pose_xy_yaw=base,
        )

    def make_plan(self) -> job.JobPlan:
        """Plan the job for the current corners and settings (UvAppError when impossible).

        The plan is waited for outside the session's lock: the page's other callbacks (a corner click in another
        tab, the menu, the sensors) go on meanwhile — a plan made at the click takes seconds, a scan's first
        plan on an empty disk cache a minute. If the corners or the settings changed meanwhile, the plan (of
        the request as it was at the click) is not shown and the click is refused with a message.
        """
        with self._lock:
            self._require_editable()
            request = self.request()
            ahead = self._previews.take(request)
            preview = ahead if ahead is not None else job.preview_path(self.scene, request)
            self.preview = preview
            self.planning = PLANNING_TEXT
            if self.scene.occluder_build_pending():
                self.planning += PLANNING_COLD_TEXT
        self._publish(Topic.PREVIEW, Topic.PHASE)
        try:
            plan = self._plans.take(request)  # made ahead of the click, or now (app.ui.ahead)
        finally:
            with self._lock:
                if self.preview is preview:
                    self.preview = None
                self.planning = ""
            self._publish(Topic.PHASE)
        with self._lock:
            self._require_editable()
            if request_key(self.request()) != request_key(request):
                raise InputError(
                    'the corners or the settings changed while the plan was made; click "Plan path" again'
                    " to plan them as they are now"
                )
            self.plan, self.result, self.decision, self.execution = plan, None, None, None
            self.phase = Phase.PLANNED
        self._publish(Topic.PLAN, Topic.PHASE)
        return plan

    def touch_up(self) -> job.JobPlan:
        """Plan a pass over the cells the executed run left below D_req."""
        with self._lock:
            if self.phase != Phase.DONE or self.result is None or self.plan is None:
                raise InputError(f"touch up needs a finished run; the session is {self.phase.value}")
            plan = job.plan_touch_up(self.scene, self.plan, self.result)
            self.plan, self.result, self.execution = plan, None, None
            self.phase = Phase.PLANNED
        self._publish(Topic.PLAN, Topic.PHASE)
        return plan

    def execute(self) -> None:
        """Start executing the plan in a worker thread; returns at once."""
        with self._lock:
            if self.phase != Phase.PLANNED or self.plan is None:
                raise InputError(f"nothing to execute: plan a path first (the session is {self.phase.value})")
            scale = 1.0 if self.paced else self.time_scale
            self.execution = job.execute_job(
                self.plan, time_scale=scale, scene=self.scene, backend=self.backend,
                interlocks=InterlockGuard(self.interlock_params, monitor=self.area),
            )  # fmt: skip
            self.executed_between_s = (time.monotonic(), float("nan"))
            self.phase = Phase.EXECUTING
            self._plans.cancel()  # the run has the cores
            execution = self.execution
        threading.Thread(target=self._watch, args=(execution,), name="uvbot-exec", daemon=True).start()
        self._publish(Topic.PHASE)

    def _watch(self, execution: job.JobExecution) -> None:
        error: BaseException | None = None
        try:
            execution.wait()
        except Exception as exc:
            log.exception("execution failed")
            error = exc
        with self._lock:
            if self.execution is not execution:
                return
            self.result = execution.result
            self.run_report, self.job_id = self._record(execution) if self.result is not None else (None, None)
            self.last_error = error
            if self.executed_between_s is not None:
                self.executed_between_s = (self.executed_between_s[0], time.monotonic())
            self.phase = Phase.DONE if self.result is not None else Phase.PLANNED
        self._publish(Topic.LIVE, Topic.RESULT, Topic.PHASE, *((Topic.ERROR,) if error is not None else ()))

    def stop(self) -> None:
        """Stop a running execution (the run ends early with what it has dosed)."""
        with self._lock:
            execution = self.execution if self.phase == Phase.EXECUTING else None
        if execution is not None:
            execution.stop()

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no execution runs (True) or the timeout passes (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.phase != Phase.EXECUTING:
                return True
            time.sleep(0.02)
        return False

    # ---- live state ---------------------------------------------------------------------------
    def live_dose(self) -> FloatArray | None:
        """The dose to draw now [J/m²]: live while executing, executed when done, predicted when planned."""
        with self._lock:
            if self.phase == Phase.EXECUTING and self.execution is not None:
                return np.asarray(self.execution.dose_j_per_m2)
            if self.result is not None:
                return np.asarray(self.result.executed.grid_dose_j_per_m2)
            if self.plan is not None:
                return np.asarray(self.plan.predicted.grid_dose_j_per_m2)
            return None

    def _tick_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop_ticker.is_set():
            next_t += self.live_period_s
            if self.phase == Phase.EXECUTING:
                self._publish(Topic.LIVE)
                self.live_pushes += 1
            self._stop_ticker.wait(max(0.0, next_t - time.monotonic()))
            next_t = max(next_t, time.monotonic() - self.live_period_s)

    # ---- verdict ------------------------------------------------------------------------------
    def decide(self, verdict: str, *, operator: str | None = None, reason: str | None = None) -> Decision:
        """Sign off "approved" or "rejected": the signed report folder (certificate included), the history.

        Raises:
            InputError: no finished run, no operator name, or a FAIL approved without a written reason.
        """
        with self._lock:
            if self.phase != Phase.DONE or self.result is None:
                raise InputError(f"approve/reject needs a finished run; the session is {self.phase.value}")
            if self.run_report is None:
                self.run_report = self.station.run_report(self.plan, self.result, self.execution, surface=self.surface)
            signed, out = self.station.sign(self.plan, self.result, self.run_report, self.job_id, verdict,
                                            operator=operator, reason=reason)  # fmt: skip
            self.decision = Decision(verdict=signed.decision, timestamp=signed.at_utc, report_dir=out)
            self.phase = Phase.APPROVED if signed.approved else Phase.REJECTED
        self._publish(Topic.RESULT, Topic.PHASE)
        return self.decision

    def _record(self, execution: Any) -> tuple[dict[str, Any] | None, int | None]:
        """The finished run's report and its job in the history (a history failure is logged, not fatal)."""
        try:
            report = self.station.run_report(self.plan, self.result, execution, surface=self.surface)
            return report, self.station.record_run(report)
        except Exception:
            log.exception("could not record the run in the history")
            return None, None

    # ---- interlocks and labels ----------------------------------------------------------------
    def set_surface(self, name: str) -> None:
        """The surface's name for the history and the certificate."""
        self.surface = str(name)[:200]

    def set_arming_delay(self, seconds: float) -> None:
        """The arming countdown of the next runs [s]."""
        with self._lock:
            self.interlock_params = dataclasses.replace(self.interlock_params, arming_delay_s=float(seconds))
        self._publish(Topic.SETTINGS)

    def person_in_area(self, present: bool, *, source: str = "web app") -> None:
        """A person entered (True) or left (False) the treated area: the lamp goes off, the run is held."""
        self.area.report(source, "person in the area (reported in the web app)" if present else None)
        self._publish(Topic.LIVE)

    def resume(self) -> None:
        """Resume a run held by an interlock once the area is clear (the countdown runs again)."""
        with self._lock:
            execution = self.execution if self.phase == Phase.EXECUTING else None
        if execution is None or execution.interlocks is None:
            raise InputError("nothing to resume: no run is held")
        execution.interlocks.resume()
