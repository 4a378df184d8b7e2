"""The robot side of a job's plan: drive-along sweeps or base parts, per-part coverage, IK, timing."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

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
from app.planning.surface_grid import SurfaceOffset, region_grid
from app.robot.base_route import base_route
from app.robot.fetch import kinematics, lamp_ik, lamp_path_from_trajectory
from app.world.obstacles import ObstacleBox, obstacle_boxes

if TYPE_CHECKING:  # the robot modules load pinocchio, TOPP-RA and ruckig: imported where first needed
    from app.robot.base_placement import BasePart
    from app.robot.lamp_timing import TimedPath
    from app.robot.trajectory import JointTrajectory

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


@dataclasses.dataclass(frozen=True, kw_only=True)
class _PartContext:
    """What every part of a part-by-part plan is planned with."""

    lamp: Lamp
    required_dose_j_per_m2: float
    params: CoverageParams
    boxes: list[ObstacleBox]
    offset: SurfaceOffset | None
    cell_m: float

    def check(self, part: BasePart) -> _VerifiedPart:
        """The part's plan; base placement calls this to verify a candidate (raising when it fails)."""
        return _plan_part(part, self)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _VerifiedPart:
    """A part's own region, coverage and timed arm motion, as ``BasePart.verified``."""

    region: Region
    coverage: CoveragePlan
    timed: TimedPath
    notes: list[str]


def _plan_part(part: BasePart, ctx: _PartContext) -> _VerifiedPart:
    """One part's coverage plan and timed arm motion from its base pose (IK with box collision).

    Where the arm cannot hold the planned speed, the part is re-planned at the speed it can hold.

    Raises:
        UnreachableError: The part's lamp path cannot be followed from this base pose (why, where).
    """
    from app.robot.base_placement import make_box_collision_checker
    from app.robot.ik import LampIk
    from app.robot.lamp_timing import time_lamp_path

    T = part.T_world_base
    # Rule: a part's arm-driven lanes run at one speed. Per-lane speeds save no time on these short lanes and
    # lose dose at the outer lanes' turn-arounds on the lagging simulator; bench/bench_ik.py's part-by-part
    # plan measures the executed minimum dose this keeps ≥ D_req.
    params = dataclasses.replace(ctx.params, per_lane_speeds=False)
    sub = make_region(_clean_outline(part.polygon_world_m), lane_direction=part.lane_direction_world)
    sub_grid = region_grid(sub, cell_m=max(ctx.cell_m, 0.01), surface_offset=ctx.offset)
    boxes = ctx.boxes
    ik = LampIk(kinematics(), collision=make_box_collision_checker(lamp_ik(), boxes, T)) if boxes else lamp_ik()
    notes: list[str] = []
    prm = params
    replanned = False
    while True:  # at most one re-plan at a lower speed
        cov = plan_coverage(sub, ctx.lamp, ctx.required_dose_j_per_m2, prm, surface=sub_grid, surface_offset=ctx.offset)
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
    return _VerifiedPart(region=sub, coverage=cov, timed=timed, notes=notes)


SETTLE_S = 1.0
"""The arm holds still this long at the start of each lamp path before the lamp goes on (≈ 3 controller time
constants), so the lamp starts the path from rest at its first waypoint instead of still catching up."""


def _join_motions(
    motions: list[JointTrajectory],
    boxes: list[ObstacleBox],
    *,
    change_sides: Callable[[FloatArray, FloatArray, FloatArray, FloatArray], JointTrajectory | None] | None = None,
    settle_s: float = SETTLE_S,
) -> JointTrajectory:
    """The whole job's joint trajectory from the parts' (or sides') lamp-on motions, in order.

    From the initial pose the arm moves to each motion's first configuration and settles (SETTLE_S) before
    the lamp goes on; between motions that start from another base pose it tucks and the base drives there
    around the boxes — unless ``change_sides(q_from, T_from, q_to, T_to)`` gives a move between them (a
    sweep's U-turn round the table's end with the arm out).
    """
    from app.robot.kinematics import INITIAL_POSE, TUCK_POSE
    from app.robot.trajectory import JointTrajectory, hold
    from app.robot.transfers import transfer

    vlim = kinematics().velocity_limit
    trajs: list[JointTrajectory] = []
    q_prev = np.asarray(INITIAL_POSE, dtype=np.float64)
    T_prev = motions[0].Ts_world_base[0]
    for k, tr in enumerate(motions):
        T0 = tr.Ts_world_base[0]
        q0 = tr.q[0]
        turn = None
        if k > 0 and not np.allclose(T0, T_prev):
            turn = change_sides(q_prev, T_prev, q0, T0) if change_sides is not None else None
            if turn is None:
                trajs.append(transfer(q_prev, TUCK_POSE, T_prev, velocity_limit=vlim, part_index=-1))
                trajs.append(_drive(TUCK_POSE, T_prev, T0, boxes))
                q_prev = np.asarray(TUCK_POSE, dtype=np.float64)
        if turn is not None:
            trajs.append(turn)  # the arm reached q0 on the way
        else:
            trajs.append(transfer(q_prev, q0, T0, velocity_limit=vlim, part_index=k))
        if settle_s > 0:
            trajs.append(hold(q0, T0, settle_s, part_index=k))  # arrive before the lamp goes on
        trajs.append(tr)
        q_prev, T_prev = tr.q[-1], tr.Ts_world_base[-1]
    return JointTrajectory.concatenate(trajs)


def _drive(q: npt.ArrayLike, T_from: FloatArray, T_to: FloatArray, boxes: list[ObstacleBox]) -> JointTrajectory:
    """The base's drive between two poses around the boxes, arm held at q, lamp off."""
    from app.robot.transfers import base_drive

    legs = base_route(T_from, T_to, boxes)
    via = [b[:2, 3] for _, b in legs[:-1]]
    return base_drive(np.asarray(q, float), T_from, T_to, via_xy_m=np.array(via) if via else None)


SWEEP_SETTLE_S = 0.0
"""A sweep's side starts at once (no SETTLE_S): its first lane starts from rest with the base, commanded τ ahead,
so the lamp follows it from the start; on the lagging simulator the demo table's executed map was the same
(minimum 84.27 J/m², mean 95.62) with a 1 s settle, 0.3 s or none, and the job 2 s shorter."""
U_TURN_BEYOND_M = np.arange(0.0, 0.61, 0.05)
"""How far past the sides' ends a U-turn may first drive to clear the table's end, tried in turn [m]."""
U_TURN_CHECK_EVERY = 10
"""A U-turn's base and arm are checked for collisions every this many samples (0.1 s)."""


def _u_turn(
    q_from: FloatArray,
    T_from: FloatArray,
    q_to: FloatArray,
    T_to: FloatArray,
    *,
    boxes: list[ObstacleBox],
    floor_free: Callable[[float, float], bool] | None,
    in_collision_at: Callable[[FloatArray, FloatArray], bool],
) -> JointTrajectory | None:
    """A sweep's change of sides round the table's end with the arm out (no tuck), or None when there is none.

    The nearest U-turn whose base stays clear of the boxes and on free floor and whose arm hits no box.
    """
    from app.robot.base_route import base_clear
    from app.robot.transfers import u_turn

    vlim = kinematics().velocity_limit
    for beyond in U_TURN_BEYOND_M:
        turn = u_turn(q_from, q_to, T_from, T_to, velocity_limit=vlim, beyond_m=float(beyond))
        if turn is None:
            return None
        check = np.unique(np.append(np.arange(0, turn.times_s.size, U_TURN_CHECK_EVERY), turn.times_s.size - 1))
        xy = turn.Ts_world_base[check, :2, 3]
        if not np.all(base_clear(xy, boxes)):
            continue
        if floor_free is not None and not all(floor_free(float(x), float(y)) for x, y in xy):
            continue
        if any(in_collision_at(turn.q[i], turn.Ts_world_base[i]) for i in check):
            continue
        return turn
    return None


class RobotPlanning(NamedTuple):
    """What the robot side of planning hands the job: coverage per part, the robot plan, paths, notes."""

    coverage: list[CoveragePlan]
    robot: RobotPlan | None
    """None when the lamp path is flown without the robot."""
    paths: list[LampPath]
    """The planned lamp paths the predicted dose is accumulated from."""
    notes: list[str]


def _plan_sweeps(
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    *,
    grid: SurfaceSamples,
    scene: Scene | None,
    boxes: list[ObstacleBox],
    offset: SurfaceOffset | None,
) -> RobotPlanning:
    """The whole region as one lane layout, driven along by the base from one or both sides of the table.

    Returns:
        The sides' coverage, the robot plan and the planned lamp path of the whole job (forward kinematics of
        its trajectory).

    Raises:
        UnreachableError: The region cannot be swept (too deep, tilted, blocked); the caller falls back to parts.
    """
    from app.robot.base_placement import make_box_collision_checker
    from app.robot.lamp_timing import TimedPath
    from app.robot.sweep import SideChecks, SweepParams, assign_sides, plan_side

    sp = SweepParams()
    kin = kinematics()
    params = dataclasses.replace(
        params,
        max_speed_m_per_s=min(params.max_speed_m_per_s, sp.base_max_speed_m_per_s),
        accel_m_per_s2=min(params.accel_m_per_s2, sp.base_accel_m_per_s2),
        braking_lane_ends=True,  # the base brakes on the lane's line: no run-ups past the region's ends
    )
    ik = lamp_ik()

    def in_collision_at(q: FloatArray, T_world_base: FloatArray) -> bool:
        return bool(boxes) and make_box_collision_checker(ik, boxes, T_world_base)(q)

    floor_free = scene.floor_free if scene is not None else None
    failures = []
    for direction in (None, region.plane.T_world_plane[:3, 1]):
        # Lanes along the region's longest direction first, then across it (a patch in a long table's middle).
        if direction is not None:
            region = make_region(region.corners_world_m, lane_direction=direction)
        try:
            cov = plan_coverage(region, lamp, required_dose_j_per_m2, params, surface=grid, surface_offset=offset)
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

    def change_sides(
        q_from: FloatArray, T_from: FloatArray, q_to: FloatArray, T_to: FloatArray
    ) -> JointTrajectory | None:
        return _u_turn(q_from, T_from, q_to, T_to, boxes=boxes, floor_free=floor_free, in_collision_at=in_collision_at)

    trajectory = _join_motions([s.trajectory for s in sides], boxes, change_sides=change_sides, settle_s=SWEEP_SETTLE_S)
    lamp_path = lamp_path_from_trajectory(trajectory)  # forward kinematics once, for the whole job
    parts: list[RobotPart] = []
    for k, side in enumerate(sides):
        tr = side.trajectory
        timed = TimedPath(trajectory=tr, ik=side.ik, sample_segment=np.arange(len(side.lanes)), speed_changes=(),
                          max_path_deviation_m=0.0)  # fmt: skip
        on = (trajectory.part_index == k) & trajectory.lamp_on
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
    return RobotPlanning([p.coverage for p in parts], plan, [lamp_path], notes)


def _hand_placed_part(region: Region, base_pose_xy_yaw: tuple[float, float, float], ctx: _PartContext) -> BasePart:
    """The whole region as one part from the base pose given by hand, lanes along the base's y axis.

    Raises:
        UnreachableError: The region cannot be covered from there (why, and what to do).
    """
    from app.robot.base_placement import BasePart

    T = planar_pose(*base_pose_xy_yaw)
    part = BasePart(
        T_world_base=T,
        polygon_world_m=region.polygon_world_m,
        lane_direction_world=T[:3, 1].copy(),
        area_m2=region.area_m2,
    )
    try:
        return dataclasses.replace(part, verified=ctx.check(part))
    except UnreachableError as exc:
        raise UnreachableError(
            f"from the base pose given by hand (x = {T[0, 3]:.2f}, y = {T[1, 3]:.2f} m, yaw ="
            f" {math.degrees(base_pose_xy_yaw[2]):.0f}°): {exc}; move the base or let the"
            " planner place it"
        ) from None


def _placed_parts(region: Region, scene: Scene | None, ctx: _PartContext) -> list[BasePart]:
    """Base poses placed by the planner, each covering a part of the region (verified by ``ctx.check``).

    Raises:
        UnreachableError: No layout of parts covers the region.
    """
    from app.robot.base_placement import plan_base_parts

    params = ctx.params
    probe = plan_coverage(region, ctx.lamp, ctx.required_dose_j_per_m2, params)  # lanes run past each part by
    return plan_base_parts(  # overshoot + run-up
        region.polygon_world_m,
        region.plane.normal,
        params.height_m,
        ctx.lamp.footprint_radius_m(params.height_m),
        ik=lamp_ik(),
        obstacles=ctx.boxes,
        floor_free=(scene.floor_free if scene is not None else None),
        run_up_m=params.run_up_m,
        lane_extension_m=probe.overshoot_m + probe.run_up_m,
        check_part=ctx.check,
    )


def _plan_from_parts(parts: list[BasePart], boxes: list[ObstacleBox], notes: list[str]) -> RobotPlanning:
    """The robot plan of verified parts: their arm motions joined by transfers and base drives."""
    robot_parts: list[RobotPart] = []
    motions = []
    for k, part in enumerate(parts):
        verified = part.verified
        assert isinstance(verified, _VerifiedPart)  # placed parts are all verified by _PartContext.check
        notes += [f"part {k + 1}: {n}" for n in verified.notes]
        tr = verified.timed.trajectory
        motions.append(dataclasses.replace(tr, part_index=np.full(tr.times_s.size, k)))
        robot_parts.append(
            RobotPart(T_world_base=part.T_world_base, region=verified.region, coverage=verified.coverage,
                      timed=verified.timed)
        )  # fmt: skip
    trajectory = _join_motions(motions, boxes)
    reach = float(np.mean([p.timed.ik.reachable_fraction for p in robot_parts]))
    plan = RobotPlan(parts=tuple(robot_parts), trajectory=trajectory, reachable_fraction=reach, notes=tuple(notes))
    return RobotPlanning([p.coverage for p in robot_parts], plan, [lamp_path_from_trajectory(trajectory)], notes)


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
) -> RobotPlanning:
    """The robot side of a plan, by mode: lamp path only, drive-along sweep, hand-placed base, or placed parts.

    A sweep that cannot be planned falls back to parts placed by the planner.

    Raises:
        UnreachableError: No mode covers the region (the message says why for each one tried).
    """
    offset = scene.surface_offset if scene is not None else None
    if not use_robot:
        # The plane-grid check: occlusion is judged on the real-surface map.
        cov = plan_coverage(region, lamp, required_dose_j_per_m2, params, surface=grid, surface_offset=offset)
        return RobotPlanning([cov], None, [cov.path], [])

    from app.robot.sim_backend import SimParams

    boxes = obstacle_boxes(scene.cloud.points_m, region.polygon_world_m) if scene is not None else []
    notes: list[str] = []
    sweep_failure: str | None = None
    if base_pose_xy_yaw is None and sweep:
        try:
            # A sweep's lane ends are the base braking on the lane line and its lane changes happen at rest, so
            # the controller's lag does not cut them short: no extra run-up (tests/test_sweep.py executes the
            # demo table and a small patch on the lagging simulator and checks their lane ends).
            return _plan_sweeps(
                region, lamp, required_dose_j_per_m2, params, grid=grid, scene=scene, boxes=boxes, offset=offset
            )
        except UnreachableError as exc:
            sweep_failure = f"no drive-along sweep: {exc}"
            notes.append(f"{sweep_failure}; the region is covered part by part")
    # The arm's controller lags by τ and cuts turn-around corners by about speed·τ: arm-driven lanes run up
    # for 2τ so their ends are still dosed by the lamp on the lane line.
    params = dataclasses.replace(params, run_up_time_s=max(params.run_up_time_s, 2 * SimParams().controller_lag_s))
    ctx = _PartContext(
        lamp=lamp, required_dose_j_per_m2=required_dose_j_per_m2, params=params, boxes=boxes, offset=offset,
        cell_m=cell_m,
    )  # fmt: skip
    if base_pose_xy_yaw is not None:
        return _plan_from_parts([_hand_placed_part(region, base_pose_xy_yaw, ctx)], boxes, notes)
    try:
        parts = _placed_parts(region, scene, ctx)
    except UnreachableError as exc:
        if sweep_failure is None:
            raise
        raise UnreachableError(f"{sweep_failure}; and part by part: {exc}") from None
    return _plan_from_parts(parts, boxes, notes)
