"""The robot side of shadow passes: each tilted pass solved for the Fetch and appended to the job's motion."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import UnreachableError
from app.lamp_path import LampPath, LampWaypoints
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

SETTLE_S = 0.0
"""The arm holds still this long before a pass's lamp goes on [s]: none, as before a sweep's side (the command
runs τ ahead of the lagging controller, and the executed dose comes from the motion actually made)."""


SHADOW_ROUNDS = 2
"""Shadow passes are planned on the predicted dose, then once more on what the first round left short."""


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
    """Up to SHADOW_ROUNDS rounds of shadow passes, each on the dose the plan so far predicts, until it passes.

    Dose is additive: each round's predicted map is the map before it plus the dose of the motion the round
    appended (its lamp path from forward kinematics, at its own times, so the lamp's decay holds too); the
    lanes' map is not recomputed.
    """
    from app.job.maps import dose_maps

    notes: list[str] = []
    shadow_s = 0.0
    for _ in range(SHADOW_ROUNDS):
        if predicted.surface is None or predicted.surface_dose_j_per_m2 is None:
            break
        if predicted.surface_verdict is not None and predicted.surface_verdict.passed:
            break
        shadow = add_shadow_passes(scene, region, lamp, required_dose_j_per_m2, predicted.surface,
                                   predicted.surface_dose_j_per_m2, robot, paths)  # fmt: skip
        notes += shadow.notes
        shadow_s += shadow.lamp_on_s
        robot, paths = shadow.robot, shadow.paths
        prior = dataclasses.replace(predicted, surface=shadow.surface)
        predicted, _, _ = dose_maps(lamp, grid, shadow.surface, required_dose_j_per_m2, occluder=scene.occluder,
                                    apply_decay=apply_decay, paths=shadow.added, prior=prior)  # fmt: skip
        if not shadow.added:
            break
    if shadow_s > 0:
        notes.append(f"shadow passes: {shadow_s:.1f} s lamp-on in all")
    return ShadowRounds(predicted, robot, paths, notes, shadow_s)


class ShadowAddition(NamedTuple):
    """The job's plan with its shadow passes."""

    surface: SurfaceSamples
    """The real-surface samples, with the samples no reachable lamp pose lights marked ``unreachable``."""
    robot: RobotPlan | None
    paths: list[LampPath]
    """The whole job's planned lamp paths, the passes included."""
    notes: list[str]
    lamp_on_s: float
    """Lamp-on time of the shadow passes [s] (as executed by the robot when there is one)."""
    added: list[LampPath]
    """The lamp paths of what was appended only (their dose adds to the plan's before)."""


def add_shadow_passes(
    scene: Scene,
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    surface: SurfaceSamples,
    dose_j_per_m2: FloatArray,
    robot: RobotPlan | None,
    paths: list[LampPath],
) -> ShadowAddition:
    """Plan tilted passes for the samples the plan leaves below D_req and append them to the job.

    With a robot, the planner's candidate lines are filtered by the arm's reach from the job's stands and
    each line it picks is flown (IK with the swept-sphere check) before it is kept: lines the arm cannot fly
    are replaced by others, and samples only they would light count as unreachable by light.
    """
    boxes = obstacle_boxes(scene.cloud.points_m, region.polygon_world_m)
    flyer = None if robot is None else _Flyer(robot, boxes)
    sp = plan_shadow_passes(
        lamp, surface, dose_j_per_m2, required_dose_j_per_m2, occluder=scene.occluder, up=region.plane.normal,
        boxes=boxes, reachable=None if flyer is None else flyer.reachable, fly=None if flyer is None else flyer.fly,
    )  # fmt: skip
    unreachable = sp.unreachable.copy()
    notes = list(sp.notes)
    samples = dataclasses.replace(surface, unreachable=unreachable)
    if not sp.passes:
        return ShadowAddition(samples, robot, paths, notes, 0.0, [])
    if robot is None or flyer is None:
        t0 = max((p.times_s[-1] for p in paths), default=0.0)
        extra = []
        for p in sp.passes:
            extra.append(p.lamp_path(t0_s=t0))
            t0 = extra[-1].times_s[-1]
        return ShadowAddition(samples, None, [*paths, *extra], notes, sp.duration_s, extra)
    motions = flyer.timed(sp.passes)
    if not motions:
        return ShadowAddition(samples, robot, paths, notes, 0.0, [])
    from app.robot.fetch import lamp_path_from_trajectory
    from app.robot.trajectory import JointTrajectory

    tail = _append(robot.trajectory, motions, boxes, first_index=len(robot.parts))
    trajectory = JointTrajectory.concatenate([robot.trajectory, tail])
    # The appended motion's own lamp path, at the whole job's times (concatenate shifts the tail to follow).
    n_tail = tail.times_s.size
    tail_path = lamp_path_from_trajectory(dataclasses.replace(
        tail, times_s=trajectory.times_s[-n_tail:]))  # fmt: skip
    lamp_on = float(sum(m.times_s[-1] - m.times_s[0] for m in motions))
    new_robot = dataclasses.replace(robot, trajectory=trajectory, notes=(*robot.notes, *notes))
    return ShadowAddition(samples, new_robot, [lamp_path_from_trajectory(trajectory)], notes, lamp_on, [tail_path])


class _Flyer:
    """The robot's side of the shadow planner: a quick reach test, and flying a pass from the job's stands."""

    def __init__(self, robot: RobotPlan, boxes: list[ObstacleBox]) -> None:
        from app.robot.fetch import lamp_ik

        self.boxes = boxes
        self.ik_free = lamp_ik()
        base = [p.T_world_base for p in robot.parts] + [robot.trajectory.Ts_world_base[-1]]
        # The job's stands, each also slid along its heading (a sweep's base drives along the table: the same
        # line of floor, free of the table) in SLIDE_STEP_M steps, so that neighbouring passes share a stand.
        self.stands: dict[tuple[int, int], FloatArray] = {}
        for i, T in enumerate(base):
            heading = T[:3, 0] / np.linalg.norm(T[:3, 0])
            for step in range(-MAX_SLIDE_STEPS, MAX_SLIDE_STEPS + 1):
                slid = T.copy()
                slid[:3, 3] += heading * step * SLIDE_STEP_M
                self.stands[(i, step)] = slid
        self._iks: dict[tuple[int, int], object] = {}
        self._flown: dict[bytes, tuple[tuple[int, int], FloatArray]] = {}
        self.end_T = robot.trajectory.Ts_world_base[-1]

    def reachable(self, positions_m: FloatArray, axes: FloatArray) -> npt.NDArray[np.bool_]:
        """Whether some stand might reach each lamp pose (the IK's optimistic wrist-centre test)."""
        ik = self.ik_free
        wrist_w = positions_m - axes * ik._wrist_to_face_m
        ok = np.zeros(positions_m.shape[0], dtype=bool)
        for T in self.stands.values():
            w_b = (wrist_w - T[:3, 3]) @ T[:3, :3]
            d = np.min(np.linalg.norm(w_b[:, None, :] - ik._shoulders[None, :, :], axis=2), axis=1)
            ok |= d <= REACH_FRACTION * ik._arm_length_m
        return ok

    def _ik(self, key: tuple[int, int]):
        from app.robot.base_placement import make_box_collision_checker
        from app.robot.fetch import kinematics, lamp_ik
        from app.robot.ik import LampIk

        if key not in self._iks:
            T = self.stands[key]
            self._iks[key] = (
                LampIk(kinematics(), collision=make_box_collision_checker(lamp_ik(), self.boxes, T))
                if self.boxes
                else lamp_ik()
            )
        return self._iks[key]

    def _order(self, waypoints: LampWaypoints) -> list[tuple[int, int]]:
        mid = waypoints.positions_m.mean(axis=0)
        keys = sorted(self.stands, key=lambda k: float(np.linalg.norm(self.stands[k][:2, 3] - mid[:2])))
        return keys[:FLY_STANDS]

    def fly(self, waypoints: LampWaypoints) -> bool:
        """Whether the arm flies the line from one of the nearest stands (IK along it, swept-sphere checked).

        The line's middle is solved first (one cold IK): most lines the arm cannot fly fail there, before the
        whole line's warm-started IK and timing.
        """
        from app.robot.lamp_timing import time_lamp_path, to_base

        mid = waypoints.positions_m.mean(axis=0, keepdims=True)
        for key in self._order(waypoints):
            ik = self._ik(key)
            p_b, a_b = to_base(self.stands[key], mid, waypoints.axes[:1])
            q_mid, reason, _, _ = ik.solve_one(p_b[0], a_b[0])  # type: ignore[attr-defined]
            if reason != "ok":
                continue
            try:
                tp = time_lamp_path(ik, waypoints, self.stands[key], q_start=q_mid)  # type: ignore[arg-type]
            except UnreachableError:
                continue
            self._flown[_line_key(waypoints)] = (key, tp.trajectory.q[0])
            return True
        return False

    def timed(self, passes: tuple[ShadowPass, ...]) -> list[JointTrajectory]:
        """Each pass timed at its planned speeds from the stand its line was flown from, in visiting order."""
        from app.robot.lamp_timing import time_lamp_path

        flown = []
        for p in passes:
            w = p.waypoints
            key, q0 = self._flown.get(_line_key(w), (self._order(w)[0], None))
            try:
                tr = time_lamp_path(self._ik(key), w, self.stands[key], q_start=q0).trajectory  # type: ignore[arg-type]
            except UnreachableError:  # the trimmed pass from a cold start
                try:
                    tr = time_lamp_path(self._ik(key), w, self.stands[key]).trajectory  # type: ignore[arg-type]
                except UnreachableError:
                    continue
            flown.append((key, tr))
        # Stand by stand, nearest first from where the job ends; along each, nearest pass next.
        order: list[tuple[tuple[int, int], JointTrajectory]] = []
        here = self.end_T[:3, 3]
        left = list(range(len(flown)))
        while left:
            j = min(left, key=lambda i: (float(np.linalg.norm(self.stands[flown[i][0]][:2, 3] - here[:2])), i))
            key = flown[j][0]
            same = [i for i in left if flown[i][0] == key]
            q_here = None
            while same:
                if q_here is None:
                    k = same[0]
                else:
                    k = min(same, key=lambda i: (float(np.linalg.norm(flown[i][1].q[0] - q_here)), i))
                order.append(flown[k])
                q_here = flown[k][1].q[-1]
                same.remove(k)
                left.remove(k)
            here = self.stands[key][:3, 3]
        return [tr for _, tr in order]


MAX_SLIDE_STEPS = 4
"""Stands slid up to this many SLIDE_STEP_M along their heading either way."""

FLY_STANDS = 2
"""A line is tried from this many of the nearest stands (each failed try costs a cold IK)."""

REACH_FRACTION = 0.92
"""Candidate lamp poses whose wrist centre lies beyond this fraction of the stretched arm from every shoulder
position of every stand are not tried (the IK rarely reaches them, and a failed IK costs ~1 s)."""


def _line_key(waypoints: LampWaypoints) -> bytes:
    """A line's identity (axis, direction, foot of the origin on it; to 1 mm): a line's trimmed passes share it."""
    w = waypoints
    d = w.positions_m[-1] - w.positions_m[0]
    d = d / max(float(np.linalg.norm(d)), 1e-9)
    p = w.positions_m[0] - (w.positions_m[0] @ d) * d
    return np.round(np.concatenate([w.axes[0], d, p]), 3).tobytes()


def _append(
    trajectory: JointTrajectory, motions: list[JointTrajectory], boxes: list[ObstacleBox], *, first_index: int
) -> JointTrajectory:
    """The passes after the job's trajectory: tuck and drive where the base moves, move, pass (no settle).

    Returns the appended motion alone (starting where ``trajectory`` ends).
    """
    from app.robot.base_route import base_route
    from app.robot.fetch import kinematics
    from app.robot.kinematics import TUCK_POSE
    from app.robot.trajectory import JointTrajectory
    from app.robot.transfers import base_drive, transfer

    vlim = kinematics().velocity_limit
    out = []
    q_prev, T_prev = trajectory.q[-1], trajectory.Ts_world_base[-1]
    for j, tr in enumerate(motions):
        k = first_index + j
        T0 = tr.Ts_world_base[0]
        if not np.allclose(T0, T_prev, atol=1e-6):
            out.append(transfer(q_prev, TUCK_POSE, T_prev, velocity_limit=vlim, part_index=-1))
            legs = base_route(T_prev, T0, boxes)
            via = [b[:2, 3] for _, b in legs[:-1]]
            out.append(base_drive(TUCK_POSE, T_prev, T0, via_xy_m=np.array(via) if via else None))
            q_prev = np.asarray(TUCK_POSE, dtype=np.float64)
        out.append(transfer(q_prev, tr.q[0], T0, velocity_limit=vlim, part_index=k))
        if SETTLE_S > 0:
            from app.robot.trajectory import hold

            out.append(hold(tr.q[0], T0, SETTLE_S, part_index=k))
        out.append(dataclasses.replace(tr, part_index=np.full(tr.times_s.size, k)))
        q_prev, T_prev = tr.q[-1], tr.Ts_world_base[-1]
    return JointTrajectory.concatenate(out)
