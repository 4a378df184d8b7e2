"""A disinfection job end to end: request → plan → execution → verdict → report.

The plan holds the region, lanes, speed, robot motion and predicted dose; the execution runs on a
robot backend with the executed dose accumulated live. The CLI and the web app both drive jobs
through this module and nothing else.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.dose.accumulator import DoseAccumulator
from app.dose.lamp import Lamp
from app.dose.pathogens import Pathogen, check_k, find_pathogen, required_dose_j_per_m2
from app.dose.surface import SurfaceSamples
from app.dose.verdict import Verdict, judge
from app.exceptions import CloudError, InputError
from app.io.lamp_files import load_lamp
from app.planning.coverage import CoverageParams, CoveragePlan, SpeedRule, plan_coverage
from app.planning.path import LampPath
from app.planning.region import Region, make_region
from app.planning.surface_grid import region_grid
from app.scene import Scene

if TYPE_CHECKING:  # the robot side loads pinocchio, TOPP-RA and ruckig: imported where first needed
    from app.job_robot import RobotPlan

FloatArray = npt.NDArray[np.float64]
log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobRequest:
    """What the supervisor asked for."""

    corners_world_m: FloatArray
    """Region corners in the world (= base at start) frame, in order around the boundary, shape (P, 3) [m]."""
    reduction_percent: float
    """Disinfection rate, e.g. 99.9 [%]."""
    k_m2_per_j: float | None = None
    """Custom rate constant [m²/J]; otherwise the pathogen's."""
    pathogen: str | None = None
    lamp: str = "seed-flashlight"
    height_m: float = 0.30
    speed_rule: SpeedRule = "optimal"
    safety_margin: float = 1.05
    cell_m: float = 0.005
    base_pose_xy_yaw: tuple[float, float, float] | None = None
    """Base pose chosen by hand (x [m], y [m], yaw [rad]); None lets the planner place the base."""
    use_robot: bool = True
    """Plan and execute on the (simulated) Fetch; False flies the lamp path directly (no arm)."""
    drive_along: bool = True
    """With the planner placing the base: sweep long tables with the base driving each lane (one lane layout,
    one or two sides); False: cover the region part by part, one base pose each."""
    lamp_decay: bool = False
    """Apply the lamp's measured output decay over the job."""
    adaptive_speed: bool = False
    """Slow the motion as the lamp fades so the dose stays ≥ D_req."""
    lag_compensation: bool = True
    """Command each pose the controller's lag τ ahead (feed-forward), so the actual motion follows the plan;
    False commands the plan as is (the seed paper's robot, whose lane ends the lag overdosed)."""
    real_surface_dose: bool = True
    """Also accumulate dose on the real surface points (cloud) with occlusion, when a scene exists."""

    def __post_init__(self) -> None:
        if (self.k_m2_per_j is None) == (self.pathogen is None):
            raise InputError("give either a pathogen or a custom k (m²/J), not both and not neither")
        if self.k_m2_per_j is not None:
            check_k(self.k_m2_per_j)
        if not 0.001 <= self.cell_m <= 0.05:
            raise InputError(f"cell size {self.cell_m} m is not allowed: use 0.001 … 0.05 m")
        object.__setattr__(self, "corners_world_m", np.asarray(self.corners_world_m, dtype=np.float64))

    def coverage_params(self) -> CoverageParams:
        """The coverage planner's knobs this request sets."""
        return CoverageParams(height_m=self.height_m, speed_rule=self.speed_rule, safety_margin=self.safety_margin)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DoseMaps:
    """A dose map on the region grid and, when a world model exists, on the real surface points."""

    grid: SurfaceSamples
    grid_dose_j_per_m2: FloatArray
    grid_verdict: Verdict
    surface: SurfaceSamples | None = None
    surface_dose_j_per_m2: FloatArray | None = None
    surface_verdict: Verdict | None = None

    @property
    def verdict(self) -> Verdict:
        """The verdict that counts: on the real surface when it is known, else on the plane grid."""
        return self.surface_verdict if self.surface_verdict is not None else self.grid_verdict


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobPlan:
    """Everything planned for a request, with the dose the plan predicts."""

    request: JobRequest
    lamp: Lamp
    pathogen: Pathogen | None
    k_m2_per_j: float
    required_dose_j_per_m2: float
    region: Region
    coverage: tuple[CoveragePlan, ...]
    """One coverage plan per base pose (part of the region)."""
    robot: RobotPlan | None
    """The robot plan (``app.robot`` parts with base poses and joint trajectories), when use_robot."""
    planned_path: LampPath
    """The whole job's planned lamp path, world frame."""
    predicted: DoseMaps
    warnings: tuple[str, ...]
    """What the supervisor should heed (e.g. a rate constant measured far from the lamp's wavelength)."""
    planning_time_s: float
    notes: tuple[str, ...] = ()
    """How the planner made the plan (sweep sides, lanes slowed row by row, fallbacks), for information."""
    prior: DoseMaps | None = None
    """For a touch-up: the dose the earlier run delivered, which this plan adds to."""

    @property
    def speed_m_per_s(self) -> float:
        """Planned lamp speed over the surface (the slowest part's) [m/s]."""
        return min(c.speed_m_per_s for c in self.coverage)

    @property
    def lane_spacing_m(self) -> float:
        """Lane spacing (the narrowest part's) [m]."""
        return min(c.lane_spacing_m for c in self.coverage)

    @property
    def path_length_m(self) -> float:
        """Length of the lamp path [m]."""
        p = self.planned_path.positions_m
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    @property
    def planned_duration_s(self) -> float:
        """Duration of the planned motion [s]."""
        return self.planned_path.duration_s


SUPPORT_BAND_M = 0.02
"""Real-surface points within this of the fitted plane belong to the marked surface (the verdict's);
points higher up are objects standing on it: dosed and shown, reported apart."""


def _surface_samples_3d(scene: Scene, region: Region) -> SurfaceSamples | None:
    """The cloud's points over the region; the verdict mask holds those of the marked surface itself."""
    from app.world.surface_samples_3d import surface_samples_on_cloud

    samples = surface_samples_on_cloud(scene.cloud, region, viewpoint_m=scene.viewpoint_m)  # type: ignore[arg-type]
    height = region.plane.to_plane(samples.points_m)[:, 2]
    facing = samples.normals @ region.plane.normal > np.cos(np.deg2rad(30.0))  # not the foot of an object's wall
    return dataclasses.replace(samples, inside=(np.abs(height) <= SUPPORT_BAND_M) & facing)


def _dose_maps(
    lamp: Lamp,
    grid: SurfaceSamples,
    surface: SurfaceSamples | None,
    d_req: float,
    *,
    occluder: object | None,
    apply_decay: bool,
    paths: list[LampPath],
    prior: DoseMaps | None = None,
) -> tuple[DoseMaps, DoseAccumulator, DoseAccumulator | None]:
    acc_grid, acc_surf = _accumulators(lamp, grid, surface, occluder=occluder, apply_decay=apply_decay, prior=prior)
    for p in paths:
        acc_grid.add_path(p)
        if acc_surf is not None:
            acc_surf.add_path(p)
    return maps_from(acc_grid, acc_surf, d_req), acc_grid, acc_surf


def _accumulators(
    lamp: Lamp,
    grid: SurfaceSamples,
    surface: SurfaceSamples | None,
    *,
    occluder: object | None,
    apply_decay: bool,
    prior: DoseMaps | None,
) -> tuple[DoseAccumulator, DoseAccumulator | None]:
    """Fresh accumulators for the region grid and the real surface, starting from a prior run's dose."""
    acc_grid = DoseAccumulator(
        lamp, grid, apply_decay=apply_decay, initial_dose_j_per_m2=None if prior is None else prior.grid_dose_j_per_m2
    )
    acc_surf = None
    if surface is not None:
        acc_surf = DoseAccumulator(
            lamp,
            surface,
            occluder=occluder,  # type: ignore[arg-type]
            apply_decay=apply_decay,
            initial_dose_j_per_m2=None if prior is None else prior.surface_dose_j_per_m2,
        )
    return acc_grid, acc_surf


def maps_from(acc_grid: DoseAccumulator, acc_surf: DoseAccumulator | None, d_req: float) -> DoseMaps:
    """Snapshot accumulators into dose maps with verdicts."""
    g = acc_grid.dose_j_per_m2
    out = DoseMaps(grid=acc_grid.surface, grid_dose_j_per_m2=g, grid_verdict=judge(acc_grid.surface, g, d_req))
    if acc_surf is not None:
        s = acc_surf.dose_j_per_m2
        out = dataclasses.replace(
            out, surface=acc_surf.surface, surface_dose_j_per_m2=s, surface_verdict=judge(acc_surf.surface, s, d_req)
        )
    return out


def resolve_dose(request: JobRequest, lamp: Lamp) -> tuple[Pathogen | None, float, float, list[str]]:
    """(pathogen, k [m²/J], D_req [J/m²], warnings) for a request."""
    pathogen = None
    warnings: list[str] = []
    if request.pathogen is not None:
        pathogen = find_pathogen(request.pathogen, lamp_wavelength_nm=lamp.wavelength_nm)
        k = pathogen.k_m2_per_j
        warnings += pathogen.warnings_for(lamp.wavelength_nm)
    else:
        k = check_k(request.k_m2_per_j)
    return pathogen, k, required_dose_j_per_m2(k, request.reduction_percent), warnings


def plan_job(scene: Scene | None, request: JobRequest) -> JobPlan:
    """Plan a job: region, lanes and speed per base pose, robot motion, predicted dose.

    Raises:
        UvAppError: bad corners, constants, lamp file, an unreachable region, no surface under the corners.
    """
    t0 = time.perf_counter()
    lamp = load_lamp(request.lamp, with_decay=request.lamp_decay)
    pathogen, k, d_req, warnings = resolve_dose(request, lamp)
    region = make_region(request.corners_world_m)
    params = request.coverage_params()
    surface_offset = scene.surface_offset if scene is not None else None
    if scene is not None:
        probe = region.plane.to_world(region.polygon_uv_m)
        probe = np.vstack([probe, region.plane.origin_m])
        drop = scene.surface_offset(probe, -region.plane.normal)
        if not np.any(np.isfinite(drop)):
            raise CloudError(
                "the corners are not above any surface of the scene (no point within 0.3 m below the marked plane);"
                " mark corners on a surface of the cloud"
            )
    grid = region_grid(region, cell_m=request.cell_m, surface_offset=surface_offset)
    surface3d = _surface_samples_3d(scene, region) if scene is not None and request.real_surface_dose else None
    occluder = scene.occluder if scene is not None else None
    from app.job_robot import plan_robot  # the robot side: base poses, parts, IK, timing

    coverage, robot, paths, robot_notes = plan_robot(
        region,
        lamp,
        d_req,
        params,
        grid=grid,
        scene=scene,
        use_robot=request.use_robot,
        base_pose_xy_yaw=request.base_pose_xy_yaw,
        cell_m=request.cell_m,
        sweep=request.drive_along,
    )
    notes = list(robot_notes)
    for c in coverage:
        notes += [n for n in c.speed_notes if "paper rule" not in n]
    predicted, _, _ = _dose_maps(
        lamp, grid, surface3d, d_req, occluder=occluder, apply_decay=request.lamp_decay, paths=paths
    )
    return JobPlan(
        request=request,
        lamp=lamp,
        pathogen=pathogen,
        k_m2_per_j=k,
        required_dose_j_per_m2=d_req,
        region=region,
        coverage=tuple(coverage),
        robot=robot,
        planned_path=LampPath.concatenate(paths),
        predicted=predicted,
        warnings=tuple(dict.fromkeys(warnings)),
        notes=tuple(dict.fromkeys(notes)),
        planning_time_s=time.perf_counter() - t0,
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExecutionResult:
    """What the executed motion delivered."""

    executed: DoseMaps
    duration_s: float
    """Duration of the executed motion (robot time) [s]."""
    stopped_early: bool
    executed_path: LampPath
    notes: tuple[str, ...] = ()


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
    ) -> None:
        """Prepare (not start) an execution of ``plan``; ``time_scale`` > 1 runs faster than real time."""
        if not time_scale > 0:
            raise InputError(f"time scale must be > 0; got {time_scale}")
        self.plan = plan
        self.time_scale = float(time_scale)
        self.on_state = on_state
        occluder = scene.occluder if scene is not None else None
        pred = plan.predicted
        self.acc_grid, self.acc_surface = _accumulators(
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
        self, times_s: FloatArray, positions_m: FloatArray, axes: FloatArray, lamp_on: FloatArray, state: ExecState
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
        from app.job_robot import execute_robot

        try:
            duration, notes = execute_robot(
                self.plan, time_scale=self.time_scale, stop_event=self._stop, on_samples=self._on_samples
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
) -> JobExecution:
    """Start executing a plan on the simulated robot; returns the running execution."""
    return JobExecution(plan, time_scale=time_scale, on_state=on_state, scene=scene).start()


TOUCH_UP_PAD_M = 0.01
"""A touch-up pass covers the under-dosed cells grown by this much (within the region) [m]."""


def plan_touch_up(scene: Scene | None, plan: JobPlan, result: ExecutionResult) -> JobPlan:
    """Plan a pass over the cells an executed run left below D_req only; its dose adds to that run's.

    The under-dosed cells (region grid and real surface) are covered by one region, their convex hull
    grown by 1 cm and clipped to the marked region, planned for the largest remaining deficit
    D_req − min(delivered) (cells already at D_req inside the hull get more, which is safe). The
    predicted map is the earlier run's dose plus this pass's, on the original region.

    Raises:
        InputError: nothing is under-dosed.
        UvAppError: a patch cannot be planned or reached (as for any job).
    """
    import shapely
    from shapely.geometry import MultiPoint

    from app.planning.region import MIN_CORNER_SEPARATION_M

    t0 = time.perf_counter()
    prior = result.executed
    d_req = plan.required_dose_j_per_m2
    pts, doses = [], []
    for samples, dose, verdict in (
        (prior.grid, prior.grid_dose_j_per_m2, prior.grid_verdict),
        (prior.surface, prior.surface_dose_j_per_m2, prior.surface_verdict),
    ):
        if samples is not None and dose is not None and verdict is not None and np.any(verdict.under_dosed):
            pts.append(samples.points_m[verdict.under_dosed])
            doses.append(dose[verdict.under_dosed])
    if not pts:
        raise InputError("nothing to touch up: every cell of the region reached the required dose")
    under = np.concatenate(pts)
    deficit = float(d_req - np.concatenate(doses).min())
    uv = plan.region.plane.to_plane(under)[:, :2]
    cell = plan.request.cell_m
    hull = MultiPoint(uv).convex_hull.buffer(TOUCH_UP_PAD_M, join_style="mitre").intersection(plan.region.shape)
    if hull.geom_type != "Polygon":  # a sliver of the region: cover its whole hull
        hull = hull.convex_hull
    # Clipping leaves vertices a hair apart; the region needs corners ≥ 5 mm apart.
    hull = shapely.remove_repeated_points(hull.simplify(cell / 2), tolerance=2 * MIN_CORNER_SEPARATION_M)
    corners = plan.region.plane.to_world(np.asarray(hull.exterior.coords)[:-1])  # pyright: ignore[reportAttributeAccessIssue]
    sub = make_region(corners)
    params = plan.request.coverage_params()
    surface_offset = scene.surface_offset if scene is not None else None
    grid = region_grid(sub, cell_m=max(cell, 0.01), surface_offset=surface_offset)
    from app.job_robot import plan_robot

    coverage, robot, paths, notes = plan_robot(
        sub, plan.lamp, max(deficit, 1e-3), params, grid=grid, scene=scene, use_robot=plan.request.use_robot,
        base_pose_xy_yaw=plan.request.base_pose_xy_yaw, cell_m=cell, sweep=plan.request.drive_along,
    )  # fmt: skip
    notes = [*plan.notes, *notes]
    occluder = scene.occluder if scene is not None else None
    predicted, _, _ = _dose_maps(
        plan.lamp, prior.grid, prior.surface, d_req, occluder=occluder, apply_decay=plan.request.lamp_decay,
        paths=paths, prior=prior,
    )  # fmt: skip
    notes.append(f"touch-up: {sub.area_m2 * 1e4:.0f} cm² around {len(under)} under-dosed cells,"
                 f" {deficit:.1f} J/m² more at the worst cell")  # fmt: skip
    return dataclasses.replace(
        plan,
        coverage=tuple(coverage),
        robot=robot,
        planned_path=LampPath.concatenate(paths),
        predicted=predicted,
        notes=tuple(dict.fromkeys(notes)),
        planning_time_s=time.perf_counter() - t0,
        prior=prior,
    )


def warm_up(scene: Scene | None = None) -> None:
    """Load what the first plan would otherwise wait for (a server calls this at start).

    That is the pathogen table, the robot model and IK, the compiled beam kernel and, for a scene,
    its world model.
    """
    import app.robot.sweep
    import app.robot.timing  # noqa: F401 - TOPP-RA and ruckig load on import
    from app.dose.pathogens import pathogen_library
    from app.job_robot import kinematics, lamp_ik

    pathogen_library()
    kinematics()
    lamp_ik()
    lamp = load_lamp("seed-flashlight")
    lamp.perpendicular_irradiance_w_per_m2(np.zeros(1), np.full(1, 0.3))
    if scene is not None:  # the world model's compiled kernels: dropping onto the surface, shadow tests
        centres = scene.voxels.voxel_centers_m()[:: max(1, scene.voxels.occupied_count // 64)][:64]
        up = np.array([0.0, 0.0, 1.0])
        scene.surface_offset(centres + 0.1 * up, -up)
        lit = SurfaceSamples(
            points_m=centres, normals=np.tile(up, (len(centres), 1)), area_m2=np.full(len(centres), 1e-4)
        )
        over = centres.mean(axis=0) + 0.4 * up
        lamp_path = LampPath(
            times_s=np.array([0.0, 0.1]),
            positions_m=np.array([over, over + np.array([0.01, 0.0, 0.0])]),
            axes=np.array([-up, -up]),
        )
        DoseAccumulator(lamp, lit, occluder=scene.occluder).add_path(lamp_path)
    # One small lamp-only plan: the layout's linear program, the accumulator and the verdict run once (no
    # IK: the robot model is shared and a user's plan may start meanwhile).
    corners = np.array([[0.5, -0.1, 0.7], [0.7, -0.1, 0.7], [0.7, 0.1, 0.7], [0.5, 0.1, 0.7]])
    plan_job(None, JobRequest(corners_world_m=corners, k_m2_per_j=0.1, reduction_percent=90.0, use_robot=False))
    # A grid as large as a table's: the accumulator's parallel kernel and its thread pool start here.
    table = make_region(np.array([[0.4, -0.6, 0.7], [1.1, -0.6, 0.7], [1.1, 0.6, 0.7], [0.4, 0.6, 0.7]]))
    acc = DoseAccumulator(lamp, region_grid(table, cell_m=0.005))
    acc.add_path(LampPath(times_s=np.array([0.0, 0.1]), positions_m=np.array([[0.7, 0.0, 1.0], [0.71, 0.0, 1.0]]),
                          axes=np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])))  # fmt: skip


def preview_path(scene: Scene | None, request: JobRequest) -> LampPath:
    """The lanes the planner will fly over the whole region, fast (no base placement, IK or dose maps).

    For showing at once what a "Plan path" will do while :func:`plan_job` places the base and solves
    the arm's motion (which then replaces this preview). Checked on a 1 cm grid.

    Raises:
        UvAppError: as :func:`plan_job` for the region, constants and lamp.
    """
    lamp = load_lamp(request.lamp)
    _, _, d_req, _ = resolve_dose(request, lamp)
    region = make_region(request.corners_world_m)
    params = request.coverage_params()
    offset = scene.surface_offset if scene is not None else None
    grid = region_grid(region, cell_m=max(request.cell_m, 0.01), surface_offset=offset)
    return plan_coverage(region, lamp, d_req, params, surface=grid, surface_offset=offset).path
