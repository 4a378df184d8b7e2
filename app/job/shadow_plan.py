"""The robot side of shadow passes: each tilted pass solved for the Fetch and appended to the job's motion."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.dose.verdict import judge
from app.exceptions import UnreachableError
from app.lamp_path import LampPath
from app.planning.region import Region
from app.planning.shadow_passes import ShadowPass, plan_shadow_passes
from app.world.obstacles import ObstacleBox, obstacle_boxes

if TYPE_CHECKING:
    from app.job.maps import DoseMaps
    from app.job.robot_plan import RobotPlan
    from app.job.scene import Scene
    from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

SLIDE_STEP_M = 0.25
"""A pass's base pose is a job's base pose slid along its heading by a multiple of this [m]."""

SETTLE_S = 1.0
"""The arm holds still this long before a pass's lamp goes on (as before every lamp path of the job) [s]."""


SHADOW_ROUNDS = 3
"""Shadow passes are planned on the predicted dose, then again on what the passes before left short."""

SHORT_MARGIN = 1.03
"""Samples predicted below D_req × this get shadow passes: the executed motion's lag moves a penumbra's dose by
~1 % (measured on the demo: a sample at 79.93 J/m² predicted, D_req 79.7, got 79.21 executed)."""


class ShadowRounds(NamedTuple):
    """The job after its shadow rounds."""

    predicted: DoseMaps
    robot: RobotPlan | None
    paths: list[LampPath]
    notes: list[str]
    lamp_on_s: float
    """Lamp-on time of all the shadow passes [s]."""


def shadow_rounds(
    scene: Scene,
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    grid: SurfaceSamples,
    predicted: DoseMaps,
    robot: RobotPlan | None,
    paths: list[LampPath],
    *,
    apply_decay: bool = False,
) -> ShadowRounds:
    """Up to SHADOW_ROUNDS rounds of shadow passes, each on the dose the plan so far predicts, until it passes."""
    from app.job.maps import dose_maps

    notes: list[str] = []
    shadow_s = 0.0
    for rnd in range(SHADOW_ROUNDS):
        if predicted.surface is None or predicted.surface_dose_j_per_m2 is None:
            break
        if judge(predicted.surface, predicted.surface_dose_j_per_m2, required_dose_j_per_m2 * SHORT_MARGIN).passed:
            break
        shadow = add_shadow_passes(scene, region, lamp, required_dose_j_per_m2, predicted.surface,
                                   predicted.surface_dose_j_per_m2, robot, paths,
                                   finish=rnd == SHADOW_ROUNDS - 1, short_margin=SHORT_MARGIN)  # fmt: skip
        notes += shadow.notes
        shadow_s += shadow.lamp_on_s
        robot, paths = shadow.robot, shadow.paths
        predicted, _, _ = dose_maps(lamp, grid, shadow.surface, required_dose_j_per_m2, occluder=scene.occluder,
                                    apply_decay=apply_decay, paths=paths)  # fmt: skip
    if shadow_s > 0:
        notes.append(f"shadow passes: {shadow_s:.1f} s lamp-on in all")
    return ShadowRounds(predicted, robot, paths, notes, shadow_s)


class ShadowAddition(NamedTuple):
    """The job's plan with its shadow passes."""

    surface: SurfaceSamples
    """The real-surface samples, with the samples no reachable lamp pose lights marked ``unreachable``."""
    robot: RobotPlan | None
    paths: list[LampPath]
    notes: list[str]
    lamp_on_s: float
    """Lamp-on time of the shadow passes [s] (as executed by the robot when there is one)."""


def add_shadow_passes(
    scene: Scene,
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    surface: SurfaceSamples,
    dose_j_per_m2: FloatArray,
    robot: RobotPlan | None,
    paths: list[LampPath],
    *,
    finish: bool = False,
    short_margin: float = 1.0,
) -> ShadowAddition:
    """Plan tilted passes for the samples the plan leaves below D_req and append them to the job.

    Passes the robot cannot fly (no IK from any of the job's base poses, or the arm would hit a box) are
    dropped and their samples count as unreachable by light, with a note. ``finish``: see
    :func:`app.planning.shadow_passes.plan_shadow_passes`.
    """
    boxes = obstacle_boxes(scene.cloud.points_m, region.polygon_world_m)
    sp = plan_shadow_passes(
        lamp, surface, dose_j_per_m2, required_dose_j_per_m2, occluder=scene.occluder, up=region.plane.normal,
        boxes=boxes, finish=finish, short_margin=short_margin,
    )  # fmt: skip
    unreachable = sp.unreachable.copy()
    notes = list(sp.notes)
    if not sp.passes:
        return ShadowAddition(dataclasses.replace(surface, unreachable=unreachable), robot, paths, notes, 0.0)
    if robot is None:
        t0 = max((p.times_s[-1] for p in paths), default=0.0)
        extra = []
        for p in sp.passes:
            extra.append(p.lamp_path(t0_s=t0))
            t0 = extra[-1].times_s[-1]
        return ShadowAddition(
            dataclasses.replace(surface, unreachable=unreachable), None, [*paths, *extra], notes, sp.duration_s
        )
    motions, dropped = _fly(sp.passes, robot, boxes)
    if motions:
        trajectory, blocked = _append(robot.trajectory, motions, boxes, first_index=len(robot.parts))
        flown = [m for m, _, p in motions if all(p is not b for b in blocked)]
    else:
        trajectory, blocked, flown = robot.trajectory, [], []
    for p in [*dropped, *blocked]:
        unreachable[p.served] = True
    if dropped:
        notes.append(f"shadow passes: {len(dropped)} the arm cannot fly from the job's base poses; their samples"
                     " count as unreachable by light")  # fmt: skip
    if blocked:
        notes.append(f"shadow passes: {len(blocked)} no collision-free lamp-off move reaches; their samples count"
                     " as unreachable by light")  # fmt: skip
    if not flown:
        return ShadowAddition(dataclasses.replace(surface, unreachable=unreachable), robot, paths, notes, 0.0)
    from app.robot.fetch import lamp_path_from_trajectory

    lamp_on = float(sum(m.times_s[-1] - m.times_s[0] for m in flown))
    new_robot = dataclasses.replace(robot, trajectory=trajectory, notes=(*robot.notes, *notes))
    return ShadowAddition(
        dataclasses.replace(surface, unreachable=unreachable), new_robot, [lamp_path_from_trajectory(trajectory)],
        notes, lamp_on,
    )  # fmt: skip


class _Stand:
    """A base pose's lamp IK with the box check, and the check itself (built once per pose)."""

    def __init__(self, T_world_base: FloatArray, boxes: list[ObstacleBox]) -> None:
        from app.robot.base_placement import make_box_collision_checker
        from app.robot.fetch import kinematics, lamp_ik
        from app.robot.ik import LampIk

        self.T_world_base = T_world_base
        self.in_collision = make_box_collision_checker(lamp_ik(), boxes, T_world_base) if boxes else (lambda q: False)
        self.ik = LampIk(kinematics(), collision=self.in_collision) if boxes else lamp_ik()


def _fly(
    passes: tuple[ShadowPass, ...], robot: RobotPlan, boxes: list[ObstacleBox]
) -> tuple[list[tuple[JointTrajectory, _Stand, ShadowPass]], list[ShadowPass]]:
    """Each pass's timed arm motion from the nearest base pose of the job that can fly it (swept-sphere checked)."""
    from app.robot.lamp_timing import time_lamp_path

    stands = [p.T_world_base for p in robot.parts] + [robot.trajectory.Ts_world_base[-1]]
    built: dict[tuple[int, int], _Stand] = {}
    flown, dropped = [], []
    for p in passes:
        mid = p.waypoints.positions_m.mean(axis=0)
        # The job's base poses, each also slid along its heading to beside the pass (a sweep's base drives
        # along the table: the same line of floor, free of the table) in SLIDE_STEP_M steps, so that
        # neighbouring passes share a stand; nearest first.
        cands = []
        for i, T in enumerate(stands):
            heading = T[:3, 0] / np.linalg.norm(T[:3, 0])
            for step in {0, int(round(float((mid - T[:3, 3]) @ heading) / SLIDE_STEP_M))}:
                slid = T.copy()
                slid[:3, 3] += heading * step * SLIDE_STEP_M
                cands.append(((i, step), slid))
        cands.sort(key=lambda c: float(np.linalg.norm(c[1][:2, 3] - mid[:2])))
        for key, T in cands:
            if key not in built:
                built[key] = _Stand(T, boxes)
            try:
                traj = time_lamp_path(built[key].ik, p.waypoints, T).trajectory  # type: ignore[arg-type]
            except UnreachableError:
                continue
            flown.append((key, traj, built[key], p))
            break
        else:
            dropped.append(p)
    flown.sort(key=lambda f: f[0])  # stand by stand, along each: one drive per stand
    return [(m, st, p) for _, m, st, p in flown], dropped


def _append(
    trajectory: JointTrajectory,
    motions: list[tuple[JointTrajectory, _Stand, ShadowPass]],
    boxes: list[ObstacleBox],
    *,
    first_index: int,
) -> tuple[JointTrajectory, list[ShadowPass]]:
    """The job's trajectory followed by the passes: tuck and drive where the base moves, move, settle, pass.

    Every lamp-off arm move is collision checked (:func:`app.robot.checked_transfer.checked_transfer`: direct,
    or lifted over); a pass that no checked move reaches is dropped and returned.
    """
    from app.robot.base_route import base_route
    from app.robot.checked_transfer import checked_transfer
    from app.robot.fetch import kinematics
    from app.robot.kinematics import INITIAL_POSE, TUCK_POSE
    from app.robot.trajectory import JointTrajectory, hold
    from app.robot.transfers import base_drive

    vlim = kinematics().velocity_limit
    out = [trajectory]
    dropped: list[ShadowPass] = []
    q_prev, T_prev = trajectory.q[-1], trajectory.Ts_world_base[-1]
    stand_prev: _Stand | None = None
    k = first_index
    for tr, stand, sp in motions:
        T0 = tr.Ts_world_base[0]
        legs = []
        try:
            q_at = q_prev
            if not np.allclose(T0, T_prev, atol=1e-6):
                prev = stand_prev if stand_prev is not None else _Stand(T_prev, boxes)
                legs.append(checked_transfer(q_prev, TUCK_POSE, T_prev, velocity_limit=vlim, ik=prev.ik,
                                             in_collision=prev.in_collision, part_index=-1, lift_to=False,
                                             vias=(INITIAL_POSE,)))  # fmt: skip
                route = base_route(T_prev, T0, boxes)
                via = [b[:2, 3] for _, b in route[:-1]]
                legs.append(base_drive(TUCK_POSE, T_prev, T0, via_xy_m=np.array(via) if via else None))
                q_at = np.asarray(TUCK_POSE, dtype=np.float64)
            legs.append(checked_transfer(q_at, tr.q[0], T0, velocity_limit=vlim, ik=stand.ik,
                                         in_collision=stand.in_collision, part_index=k,
                                         vias=(INITIAL_POSE,)))  # fmt: skip
        except UnreachableError:
            dropped.append(sp)
            continue
        out += legs
        out.append(hold(tr.q[0], T0, SETTLE_S, part_index=k))
        out.append(dataclasses.replace(tr, part_index=np.full(tr.times_s.size, k)))
        q_prev, T_prev, stand_prev = tr.q[-1], tr.Ts_world_base[-1], stand
        k += 1
    return JointTrajectory.concatenate(out), dropped
