"""The robot side of a job's plan: drive-along sweeps or base parts, per-part coverage, IK, timing."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import UnreachableError
from app.geometry import planar_pose
from app.job.scene import Scene
from app.lamp_path import LampPath
from app.planning.coverage import CoverageParams, CoveragePlan, plan_coverage
from app.planning.region import MIN_CORNER_SEPARATION_M, Region, make_region
from app.planning.surface_grid import region_grid
from app.robot.base_route import base_route
from app.robot.fetch import kinematics, lamp_ik, lamp_path_from_trajectory
from app.world.obstacles import ObstacleBox, floor_free_from, obstacle_boxes

if TYPE_CHECKING:  # the robot modules load pinocchio, TOPP-RA and ruckig: imported where first needed
    from app.robot.timing import JointTrajectory, TimedPath

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotPart:
    """One base pose, the part of the region it covers, and its timed arm motion."""

    T_world_base: FloatArray
    region: Region
    coverage: CoveragePlan
    timed: TimedPath


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotPlan:
    """The whole job's robot motion: parts in visiting order and one joint trajectory through them."""

    parts: tuple[RobotPart, ...]
    trajectory: JointTrajectory
    """The whole job's joint trajectory (transfers, lanes, base drives)."""
    reachable_fraction: float
    notes: tuple[str, ...]
    mode: str = "parts"
    """How the base moves: "drive_along" (the base drives the lanes, one part per side of the table) or
    "parts" (one fixed base pose per part)."""

    @property
    def base_poses_xy_yaw(self) -> list[tuple[float, float, float]]:
        """(x [m], y [m], yaw [rad]) of each part's base pose."""
        return [
            (
                float(p.T_world_base[0, 3]),
                float(p.T_world_base[1, 3]),
                float(math.atan2(p.T_world_base[1, 0], p.T_world_base[0, 0])),
            )
            for p in self.parts
        ]


def _clean_outline(polygon_world_m: FloatArray) -> FloatArray:
    """A part's outline without the near-duplicate vertices that clipping one polygon by another leaves."""
    keep = [0]
    for i in range(1, len(polygon_world_m)):
        if np.linalg.norm(polygon_world_m[i] - polygon_world_m[keep[-1]]) >= 2 * MIN_CORNER_SEPARATION_M:
            keep.append(i)
    while (
        len(keep) > 3 and np.linalg.norm(polygon_world_m[keep[-1]] - polygon_world_m[0]) < 2 * MIN_CORNER_SEPARATION_M
    ):
        keep.pop()
    return polygon_world_m[keep]


def _plan_part(
    part: object,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    *,
    boxes: list[ObstacleBox],
    offset: object,
    cell_m: float,
) -> tuple[Region, CoveragePlan, object, list[str]]:
    """One part's coverage plan and timed arm motion from its base pose (IK with box collision).

    Where the arm cannot hold the planned speed, the part is re-planned at the speed it can hold.

    Raises:
        UnreachableError: The part's lamp path cannot be followed from this base pose (why, where).
    """
    from app.robot.base_placement import make_box_collision_checker
    from app.robot.ik import LampIk
    from app.robot.timing import time_lamp_path

    T = part.T_world_base  # type: ignore[attr-defined]
    # One speed for all of a part's lanes: on the lagging simulator, per-lane speeds on these short arm-driven
    # lanes saved nothing (demo table: 235 s vs 234 s) and lost dose at the outer lanes' turn-arounds
    # (executed minimum 77.0 vs 80.6 J/m² for D_req 79.7).
    params = dataclasses.replace(params, per_lane_speeds=False)
    sub = make_region(_clean_outline(part.polygon_world_m), lane_direction=part.lane_direction_world)  # type: ignore[attr-defined]
    sub_grid = region_grid(sub, cell_m=max(cell_m, 0.01), surface_offset=offset)  # type: ignore[arg-type]
    ik = LampIk(kinematics(), collision=make_box_collision_checker(lamp_ik(), boxes, T)) if boxes else lamp_ik()
    notes: list[str] = []
    prm = params
    replanned = False
    while True:  # at most one re-plan at a lower speed
        cov = plan_coverage(sub, lamp, required_dose_j_per_m2, prm, surface=sub_grid, surface_offset=offset)  # type: ignore[arg-type]
        timed = time_lamp_path(ik, cov.waypoints, T)
        if not timed.speed_changes:
            break
        worst = min(c.achieved_m_per_s / c.commanded_m_per_s for c in timed.speed_changes)
        slowest = min(c.achieved_m_per_s for c in timed.speed_changes)
        if worst >= 0.9 or replanned or 2 * len(timed.speed_changes) < len(cov.lanes):
            # Slower only adds dose, and the predicted dose comes from the timed motion itself: keep it (a few
            # slow lanes near an awkward posture are not worth slowing the whole part down).
            notes.append(f"{timed.summary()}")
            break
        notes.append(
            f"the arm cannot hold {cov.speed_m_per_s:.3f} m/s ({timed.summary()}); re-planned at ≤ {slowest:.3f} m/s"
        )
        prm = dataclasses.replace(prm, max_speed_m_per_s=max(slowest * 0.98, prm.min_speed_m_per_s))
        replanned = True
    return sub, cov, timed, notes


SETTLE_S = 1.0
"""The arm holds still this long at the start of each lamp path before the lamp goes on (≈ 3 controller time
constants), so the lamp starts the path from rest at its first waypoint instead of still catching up."""


def _hold(q: FloatArray, T_world_base: FloatArray, duration_s: float, *, part_index: int, dt_s: float = 0.01) -> object:
    """A joint trajectory that stands still at q for duration_s, lamp off."""
    from app.robot.timing import JointTrajectory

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


def _join_motions(motions: list[object], boxes: list[ObstacleBox]) -> JointTrajectory:
    """The whole job's joint trajectory from the parts' (or sides') lamp-on motions, in order.

    From the initial pose the arm moves to each motion's first configuration and settles (SETTLE_S) before
    the lamp goes on; between motions that start from another base pose it tucks and the base drives there
    around the boxes.
    """
    from app.robot.kinematics import INITIAL_POSE, TUCK_POSE
    from app.robot.timing import JointTrajectory, transfer

    vlim = kinematics().velocity_limit
    trajs: list[object] = []
    q_prev = np.asarray(INITIAL_POSE, dtype=np.float64)
    T_prev = motions[0].Ts_world_base[0]  # type: ignore[attr-defined]
    for k, tr in enumerate(motions):
        T0 = tr.Ts_world_base[0]  # type: ignore[attr-defined]
        if k > 0 and not np.allclose(T0, T_prev):
            trajs.append(transfer(q_prev, TUCK_POSE, T_prev, velocity_limit=vlim, part_index=-1))
            trajs.append(_drive(TUCK_POSE, T_prev, T0, boxes))
            q_prev = np.asarray(TUCK_POSE, dtype=np.float64)
        q0 = tr.q[0]  # type: ignore[attr-defined]
        trajs.append(transfer(q_prev, q0, T0, velocity_limit=vlim, part_index=k))
        trajs.append(_hold(q0, T0, SETTLE_S, part_index=k))  # arrive before the lamp goes on
        trajs.append(tr)
        q_prev, T_prev = tr.q[-1], tr.Ts_world_base[-1]  # type: ignore[attr-defined]
    return JointTrajectory.concatenate(trajs)  # type: ignore[arg-type]


def _drive(q: FloatArray, T_from: FloatArray, T_to: FloatArray, boxes: list[ObstacleBox]) -> object:
    """The base's drive between two poses around the boxes, arm held at q, lamp off."""
    from app.robot.timing import base_drive

    legs = base_route(T_from, T_to, boxes)
    via = [b[:2, 3] for _, b in legs[:-1]]
    return base_drive(np.asarray(q, float), T_from, T_to, via_xy_m=np.array(via) if via else None)


def _plan_sweeps(
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    *,
    grid: SurfaceSamples,
    scene: Scene | None,
    boxes: list[ObstacleBox],
    offset: object,
) -> tuple[RobotPlan, LampPath]:
    """The whole region as one lane layout, driven along by the base from one or both sides of the table.

    Returns:
        The robot plan and the planned lamp path of the whole job (forward kinematics of its trajectory).

    Raises:
        UnreachableError: The region cannot be swept (too deep, tilted, blocked); the caller falls back to parts.
    """
    from app.robot.base_placement import make_box_collision_checker
    from app.robot.sweep import SideChecks, SweepParams, assign_sides, plan_side
    from app.robot.timing import TimedPath

    sp = SweepParams()
    kin = kinematics()
    params = dataclasses.replace(
        params,
        max_speed_m_per_s=min(params.max_speed_m_per_s, sp.base_max_speed_m_per_s),
        accel_m_per_s2=min(params.accel_m_per_s2, sp.base_accel_m_per_s2),
    )
    ik = lamp_ik()

    def in_collision_at(q: FloatArray, T_world_base: FloatArray) -> bool:
        return bool(boxes) and make_box_collision_checker(ik, boxes, T_world_base)(q)

    floor_free = floor_free_from(scene.cloud.points_m) if scene is not None else None
    failures = []
    for direction in (None, region.plane.T_world_plane[:3, 1]):
        # Lanes along the region's longest direction first, then across it (a patch in a long table's middle).
        if direction is not None:
            region = make_region(region.corners_world_m, lane_direction=direction)
        try:
            cov = plan_coverage(region, lamp, required_dose_j_per_m2, params, surface=grid, surface_offset=offset)  # type: ignore[arg-type]
            sides = [
                plan_side(
                    region, cov, lanes, heading_sign=sign, base_v_m=v_base, ik=ik,
                    checks=SideChecks(in_collision_at=in_collision_at, floor_free=floor_free,
                                      velocity_limit=kin.velocity_limit, params=sp, part_index=k),
                )
                for k, (sign, v_base, lanes) in enumerate(assign_sides(region, cov.lanes, boxes, sp))
            ]  # fmt: skip
            break
        except UnreachableError as exc:
            failures.append(str(exc))
    else:
        raise UnreachableError(" / across: ".join(failures))
    trajectory = _join_motions([s.trajectory for s in sides], boxes)
    lamp_path = lamp_path_from_trajectory(trajectory)  # forward kinematics once, for the whole job
    parts: list[RobotPart] = []
    for k, side in enumerate(sides):
        tr = side.trajectory
        timed = TimedPath(trajectory=tr, ik=side.ik, sample_segment=np.arange(len(side.lanes)), speed_changes=(),
                          max_path_deviation_m=0.0)  # fmt: skip
        on = (trajectory.part_index == k) & trajectory.lamp_on  # type: ignore[attr-defined]
        side_path = LampPath(times_s=lamp_path.times_s[on], positions_m=lamp_path.positions_m[on],
                             axes=lamp_path.axes[on])  # fmt: skip
        side_cov = dataclasses.replace(cov, lanes=side.lanes, waypoints=side.waypoints,
                                       speed_m_per_s=max(ln.speed_m_per_s for ln in side.lanes),
                                       path=side_path)  # fmt: skip
        parts.append(RobotPart(T_world_base=side.T_world_base_start, region=region, coverage=side_cov, timed=timed))
    notes = [
        f"drive-along sweep: {len(cov.lanes)} lanes at ≤ {cov.speed_m_per_s:.3f} m/s from {len(sides)} side(s) of the"
        " table; the base drives each lane, the arm holds the lamp and steps it across between lanes"
    ]
    if cov.speed_m_per_s > sp.base_max_speed_m_per_s:
        notes.append(
            f"the base drives the lanes at ≤ {sp.base_max_speed_m_per_s} m/s, slower than the planned"
            f" {cov.speed_m_per_s:.3f} m/s: only more dose"
        )
    plan = RobotPlan(
        parts=tuple(parts), trajectory=trajectory, reachable_fraction=1.0, notes=tuple(notes), mode="drive_along"
    )
    return plan, lamp_path


def plan_robot(
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    *,
    grid: SurfaceSamples,
    scene: Scene | None,
    use_robot: bool,
    base_pose_xy_yaw: tuple[float, float, float] | None,
    cell_m: float,
    sweep: bool = True,
) -> tuple[list[CoveragePlan], RobotPlan | None, list[LampPath], list[str]]:
    """(coverage per part, robot plan, planned lamp paths for the predicted dose, warnings)."""
    offset = scene.surface_offset if scene is not None else None
    occluder = None  # the plane-grid check: occlusion is judged on the real-surface map
    if not use_robot:
        cov = plan_coverage(
            region, lamp, required_dose_j_per_m2, params, surface=grid, surface_offset=offset, occluder=occluder
        )
        return [cov], None, [cov.path], []

    from app.robot.base_placement import BasePart, plan_base_parts
    from app.robot.sim_backend import SimParams

    # The arm's controller lags by τ and cuts turn-around corners by about speed·τ: run up for 2τ so the
    # lane ends are still dosed by the lamp on the lane line (seen in execution, not in the plan).
    sweep_params = params
    params = dataclasses.replace(params, run_up_time_s=max(params.run_up_time_s, 2 * SimParams().controller_lag_s))
    boxes = obstacle_boxes(scene.cloud.points_m, region.polygon_world_m) if scene is not None else []
    notes: list[str] = []

    def check_part(part: BasePart) -> tuple[Region, CoveragePlan, object, list[str]]:
        return _plan_part(part, lamp, required_dose_j_per_m2, params, boxes=boxes, offset=offset, cell_m=cell_m)

    sweep_failure: str | None = None
    if base_pose_xy_yaw is None and sweep:
        try:
            # A sweep's lane ends are the base braking on the lane line and its lane changes happen at rest, so
            # the controller's lag does not cut them short: no extra run-up (checked on the lagging simulator).
            plan, path = _plan_sweeps(
                region, lamp, required_dose_j_per_m2, sweep_params, grid=grid, scene=scene, boxes=boxes, offset=offset
            )
            return [p.coverage for p in plan.parts], plan, [path], list(plan.notes)
        except UnreachableError as exc:
            sweep_failure = f"no drive-along sweep: {exc}"
            notes.append(f"{sweep_failure}; the region is covered part by part")
    if base_pose_xy_yaw is not None:
        T = planar_pose(*base_pose_xy_yaw)
        part = BasePart(
            T_world_base=T,
            polygon_world_m=region.polygon_world_m,
            lane_direction_world=T[:3, 1].copy(),
            area_m2=region.area_m2,
        )
        try:
            parts = [dataclasses.replace(part, verified=check_part(part))]
        except UnreachableError as exc:
            raise UnreachableError(
                f"from the base pose given by hand (x = {T[0, 3]:.2f}, y = {T[1, 3]:.2f} m, yaw ="
                f" {math.degrees(base_pose_xy_yaw[2]):.0f}°): {exc}; move the base or let the"
                " planner place it"
            ) from None
    else:
        probe = plan_coverage(
            region, lamp, required_dose_j_per_m2, params
        )  # lanes run past each part by overshoot + run-up
        try:
            parts = plan_base_parts(
                region.polygon_world_m,
                region.plane.normal,
                params.height_m,
                lamp.footprint_radius_m(params.height_m),
                ik=lamp_ik(),
                obstacles=boxes,
                floor_free=(floor_free_from(scene.cloud.points_m) if scene is not None else None),
                run_up_m=params.run_up_m,
                lane_extension_m=probe.overshoot_m + probe.run_up_m,
                check_part=check_part,
            )
        except UnreachableError as exc:
            if sweep_failure is None:
                raise
            raise UnreachableError(f"{sweep_failure}; and part by part: {exc}") from None
    robot_parts: list[RobotPart] = []
    motions = []
    for k, part in enumerate(parts):
        sub, cov, timed, part_notes = part.verified  # type: ignore[misc]
        notes += [f"part {k + 1}: {n}" for n in part_notes]
        motions.append(dataclasses.replace(timed.trajectory, part_index=np.full(timed.trajectory.times_s.size, k)))
        robot_parts.append(RobotPart(T_world_base=part.T_world_base, region=sub, coverage=cov, timed=timed))
    trajectory = _join_motions(motions, boxes)
    reach = float(np.mean([p.timed.ik.reachable_fraction for p in robot_parts]))  # type: ignore[attr-defined]
    plan = RobotPlan(parts=tuple(robot_parts), trajectory=trajectory, reachable_fraction=reach, notes=tuple(notes))
    return [p.coverage for p in robot_parts], plan, [lamp_path_from_trajectory(trajectory)], notes
