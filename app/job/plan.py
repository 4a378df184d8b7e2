"""Planning a job: region, lanes and speed, robot motion, predicted dose; the preview, touch-up and warm-up."""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.background import Background
from app.cancel import raise_if_cancelled
from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import Occluder, prepare_occluder
from app.dose.lamp import Lamp
from app.dose.pathogens import Pathogen
from app.dose.surface import SurfaceSamples
from app.exceptions import CloudError, InputError
from app.formats.lamp_files import load_lamp
from app.job.budget import check_job_size
from app.job.maps import DoseMaps, dose_maps, surface_samples_3d
from app.job.request import JobRequest, resolve_dose
from app.job.scene import Scene
from app.lamp_path import LampPath
from app.planning.coverage import CoveragePlan, plan_coverage
from app.planning.region import Region, make_region
from app.planning.surface_grid import region_grid

if TYPE_CHECKING:  # the robot side loads pinocchio, TOPP-RA and ruckig: imported where first needed
    from app.job.maps import ExecutionResult
    from app.job.robot_plan import RobotPlan

FloatArray = npt.NDArray[np.float64]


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


def plan_job(scene: Scene | None, request: JobRequest) -> JobPlan:
    """Plan a job: region, lanes and speed per base pose, robot motion, predicted dose.

    Raises:
        UvAppError: bad corners, constants, lamp file, an unreachable region, no surface under the corners.
    """
    t0 = time.perf_counter()
    lamp = load_lamp(request.lamp, with_decay=request.lamp_decay)
    pathogen, k, required_dose_j_per_m2, warnings = resolve_dose(request, lamp)
    region = make_region(request.corners_world_m)
    params = request.coverage_params()
    check_job_size(region, lamp, height_m=request.height_m, cell_m=request.cell_m)  # refused now, not in minutes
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
    from app.job.robot_plan import plan_robot  # the robot side: base poses, parts, IK, timing

    # The real surface's samples and the scene's occluder (built on a scene's first plan) do not depend on the
    # robot side: they are made on the other core meanwhile. Each is a pure function of its inputs, so the
    # plan is the same bit for bit; an error is raised in the order it was before (surface, occluder, robot).
    if scene is not None:
        scene.prefetch_occluder()
    surface_job = (
        Background(_surface_with_shadow_rows, scene, region, name="uvbot-surface")
        if scene is not None and request.real_surface_dose
        else None
    )
    try:
        raise_if_cancelled()
        coverage, robot, paths, robot_notes = plan_robot(
            region,
            lamp,
            required_dose_j_per_m2,
            params,
            grid=grid,
            scene=scene,
            use_robot=request.use_robot,
            base_pose_xy_yaw=request.base_pose_xy_yaw,
            cell_m=request.cell_m,
            sweep=request.drive_along,
        )
    except Exception:
        _surface_and_occluder(scene, surface_job)  # their errors came first before: they still do
        raise
    surface3d, occluder = _surface_and_occluder(scene, surface_job)
    raise_if_cancelled()
    notes = list(robot_notes)
    for c in coverage:
        notes += [n for n in c.speed_notes if "paper rule" not in n]
    predicted, _, _ = dose_maps(
        lamp, grid, surface3d, required_dose_j_per_m2, occluder=occluder, apply_decay=request.lamp_decay, paths=paths
    )
    if request.shadow_passes and scene is not None:
        from app.job.shadow_plan import shadow_rounds  # tilted passes for what the lanes leave in shadow

        rounds = shadow_rounds(scene, region, lamp, required_dose_j_per_m2, grid, predicted, robot, paths,
                               apply_decay=request.lamp_decay)  # fmt: skip
        predicted, robot, paths = rounds.predicted, rounds.robot, rounds.paths
        notes += rounds.notes
    return JobPlan(
        request=request,
        lamp=lamp,
        pathogen=pathogen,
        k_m2_per_j=k,
        required_dose_j_per_m2=required_dose_j_per_m2,
        region=region,
        coverage=tuple(coverage),
        robot=robot,
        planned_path=LampPath.concatenate(paths),
        predicted=predicted,
        warnings=tuple(dict.fromkeys(warnings)),
        notes=tuple(dict.fromkeys(notes)),
        planning_time_s=time.perf_counter() - t0,
    )


def _surface_with_shadow_rows(scene: Scene, region: Region) -> SurfaceSamples | None:
    """The real surface's samples, and the built occluder's per-point rows for them.

    The rows are made while the robot side is planned, not on the predicted map's first lamp pose (they are
    pure functions of each point: the map is the same bit for bit).
    """
    samples = surface_samples_3d(scene, region)
    if samples is not None:
        prepare_occluder(scene.built_occluder(), samples.points_m)
    return samples


def _surface_and_occluder(
    scene: Scene | None, surface_job: Background[SurfaceSamples | None] | None
) -> tuple[SurfaceSamples | None, Occluder | None]:
    """The real surface's samples and the scene's occluder once both are made; an error of the surface first."""
    if surface_job is not None:
        surface_job.failed()  # wait: nothing of this plan is left running
    occluder, error = None, None
    if scene is not None:
        try:
            occluder = scene.occluder
        except Exception as exc:
            error = exc
    surface3d = surface_job.result() if surface_job is not None else None
    if error is not None:
        raise error
    return surface3d, occluder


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
    required_dose_j_per_m2 = plan.required_dose_j_per_m2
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
    deficit = float(required_dose_j_per_m2 - np.concatenate(doses).min())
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
    from app.job.robot_plan import plan_robot

    coverage, robot, paths, notes = plan_robot(
        sub, plan.lamp, max(deficit, 1e-3), params, grid=grid, scene=scene, use_robot=plan.request.use_robot,
        base_pose_xy_yaw=plan.request.base_pose_xy_yaw, cell_m=cell, sweep=plan.request.drive_along,
    )  # fmt: skip
    notes = [*plan.notes, *notes]
    occluder = scene.occluder if scene is not None else None
    predicted, _, _ = dose_maps(
        plan.lamp, prior.grid, prior.surface, required_dose_j_per_m2, occluder=occluder,
        apply_decay=plan.request.lamp_decay, paths=paths, prior=prior,
    )  # fmt: skip
    if (
        plan.request.shadow_passes
        and scene is not None
        and predicted.surface is not None
        and predicted.surface_dose_j_per_m2 is not None
    ):
        from app.job.shadow_plan import add_shadow_passes  # the same tilted passes fix a shadowed spot

        shadow = add_shadow_passes(scene, plan.region, plan.lamp, required_dose_j_per_m2, predicted.surface,
                                   predicted.surface_dose_j_per_m2, robot, paths)  # fmt: skip
        notes += shadow.notes
        if shadow.paths is not paths or shadow.surface.unreachable is not None:
            robot, paths = shadow.robot, shadow.paths
            predicted, _, _ = dose_maps(
                plan.lamp, prior.grid, shadow.surface, required_dose_j_per_m2, occluder=occluder,
                apply_decay=plan.request.lamp_decay, paths=paths, prior=prior,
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
    its world model and the free floor.
    """
    import app.robot.lamp_timing  # TOPP-RA loads on import
    import app.robot.sweep
    import app.robot.transfers  # noqa: F401 - ruckig loads on import
    from app.dose.pathogens import pathogen_library
    from app.robot.fetch import kinematics, lamp_ik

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
        scene.floor_free(0.0, 0.0)  # the floor's k-d tree, built once per scene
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
    _, _, required_dose_j_per_m2, _ = resolve_dose(request, lamp)
    region = make_region(request.corners_world_m)
    params = request.coverage_params()
    check_job_size(region, lamp, height_m=request.height_m, cell_m=max(request.cell_m, 0.01))
    offset = scene.surface_offset if scene is not None else None
    grid = region_grid(region, cell_m=max(request.cell_m, 0.01), surface_offset=offset)
    return plan_coverage(region, lamp, required_dose_j_per_m2, params, surface=grid, surface_offset=offset).path
