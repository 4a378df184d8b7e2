"""The robot side of shadow passes: each tilted pass solved for the Fetch and appended to the job's motion."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from app.cancel import raise_if_cancelled
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.dose.verdict import judge
from app.exceptions import UnreachableError
from app.lamp_path import LampPath
from app.planning.region import Region
from app.planning.shadow_passes import ShadowPass, plan_shadow_passes
from app.world.obstacles import ObstacleBox, obstacle_boxes

if TYPE_CHECKING:
    from collections.abc import Callable

    from app.job.maps import DoseMaps
    from app.job.robot_plan import RobotPlan
    from app.job.scene import Scene
    from app.robot.ik import LampIk
    from app.robot.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

SLIDE_STEP_M = 0.25
"""A pass's base pose is a job's base pose slid along its heading by a multiple of this [m]."""

SETTLE_S = 0.3
"""The arm holds still this long before a pass's lamp goes on [s]: one controller time constant, the executor
commanding τ = 0.3 s ahead. Measured on the demo table's job (16 passes, executed on the simulated Fetch):
1.0 s → 0.3 s took the job from 183.6 to 172.5 s, the executed minimum 84.33 J/m² both, and 84.49 with the
simulator lagging 0.45 s; with no hold that lag left a cell at 60.6 J/m² (D_req 79.7)."""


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
    lanes_robot, lanes_predicted = robot, predicted  # the plan before any pass
    flown: list[tuple[JointTrajectory, _Stand, ShadowPass]] = []
    boxes: tuple[ObstacleBox, ...] = ()
    for rnd in range(SHADOW_ROUNDS):
        raise_if_cancelled()
        if predicted.surface is None or predicted.surface_dose_j_per_m2 is None:
            break
        if judge(predicted.surface, predicted.surface_dose_j_per_m2, required_dose_j_per_m2 * SHORT_MARGIN).passed:
            break
        shadow = add_shadow_passes(scene, region, lamp, required_dose_j_per_m2, predicted.surface,
                                   predicted.surface_dose_j_per_m2, robot, paths,
                                   finish=rnd == SHADOW_ROUNDS - 1, short_margin=SHORT_MARGIN)  # fmt: skip
        notes += shadow.notes
        shadow_s += shadow.lamp_on_s
        flown += shadow.motions
        boxes = shadow.boxes or boxes
        added = None if apply_decay else _added_paths(robot, paths, shadow)
        robot, paths = shadow.robot, shadow.paths
        # The passes' dose on top of the plan's so far (the same lamp path's samples, each interval once); with
        # the lamp's decay the whole job again (its output depends on the lamp-on time before).
        predicted, _, _ = dose_maps(lamp, grid, shadow.surface, required_dose_j_per_m2, occluder=scene.occluder,
                                    apply_decay=apply_decay, paths=paths if added is None else added,
                                    prior=None if added is None else predicted)  # fmt: skip
    if flown and lanes_robot is not None and robot is not None and predicted.surface is not None:
        merged = _resequenced(lanes_robot, flown, boxes, robot)
        if merged is not None:  # every pass once, where the base is anyway: the same lamp-on motions
            robot, paths, merged_note, added = merged
            notes.append(merged_note)
            added = None if apply_decay else added
            predicted, _, _ = dose_maps(lamp, grid, predicted.surface, required_dose_j_per_m2, occluder=scene.occluder,
                                        apply_decay=apply_decay, paths=paths if added is None else added,
                                        prior=None if added is None else lanes_predicted)  # fmt: skip
    if shadow_s > 0:
        notes.append(f"shadow passes: {shadow_s:.1f} s lamp-on in all")
    return ShadowRounds(predicted, robot, paths, notes, shadow_s)


def _resequenced(
    lanes: RobotPlan,
    flown: list[tuple[JointTrajectory, _Stand, ShadowPass]],
    boxes: tuple[ObstacleBox, ...],
    rounds: RobotPlan,
) -> tuple[RobotPlan, list[LampPath], str, list[LampPath]] | None:
    """The passes of every round flown once, each line of floor's where the base is there anyway.

    Each round appended its own drive round the table after the lanes. Here the passes beside the lanes' first
    side are flown before the base leaves that side (the lanes' turn round the table's end then starts from
    where it did), the rest after the lanes in one floor order. The passes' own motions are unchanged (each
    starts and ends at rest at its own base pose): only the lamp-off moves differ. None when that is not
    shorter than the rounds' job or a lamp-off move of the new order hits something.

    Returns:
        The robot plan, its lamp path, a note, and the lamp path the passes add to the lanes' (the stretch
        inserted before the lanes' turn, and what follows the lanes' end): dosed on top of the lanes' dose,
        that is the whole job's.
    """
    from app.robot.fetch import lamp_path_from_trajectory
    from app.robot.trajectory import JointTrajectory

    stands = _job_stands(lanes)
    tr = lanes.trajectory
    obstacles = list(boxes)
    cut = _first_turn(tr)
    early = []
    if cut is not None:
        line = _floor_order(tr.Ts_world_base[cut], stands)[0]
        early = [m for m in flown if _floor_order(m[1].T_world_base, stands)[0] == line]
    late = [m for m in flown if all(m is not e for e in early)]
    joined, k = tr, len(lanes.parts)
    added: list[LampPath] = []
    if early:
        assert cut is not None
        T_cut = tr.Ts_world_base[cut]
        head, blocked = _append(tr.samples(0, cut + 1), _in_floor_order(early, stands, T_cut), obstacles,
                                first_index=k)  # fmt: skip
        if blocked:
            return None
        try:
            back = _lamp_off_legs(head.q[-1], head.Ts_world_base[-1], early[-1][1], tr.q[cut], _Stand(T_cut, obstacles),
                                  obstacles, part_index=-1)  # fmt: skip
        except UnreachableError:
            return None
        joined, k = JointTrajectory.concatenate([head, *back, tr.samples(cut + 1)]), k + len(early)
        resume = head.times_s.size + sum(b.times_s.size for b in back)  # the lanes' sample after the cut
        # From the excursion's first sample to where the lanes resume. The lanes' own interval at the cut (one
        # sample period at rest at the lanes' end, in their dose already) stands for the new one there, which
        # rests at the same pose for as long; they differ by the turn's first 10 ms of motion from rest.
        added.append(lamp_path_from_trajectory(joined.samples(cut + 1, resume + 1)))
    trajectory, blocked = _append(joined, _in_floor_order(late, stands, tr.Ts_world_base[-1]), obstacles,
                                  first_index=k)  # fmt: skip
    old_s = float(rounds.trajectory.times_s[-1] - rounds.trajectory.times_s[0])
    new_s = float(trajectory.times_s[-1] - trajectory.times_s[0])
    if blocked or new_s >= old_s:
        return None
    note = (f"shadow passes: the rounds' {len(flown)} passes flown once, {len(early)} before the base leaves the"
            f" lanes' first side: job {old_s:.1f} → {new_s:.1f} s")  # fmt: skip
    robot = dataclasses.replace(rounds, trajectory=trajectory)
    if late:  # from the lanes' last sample on, as each round's addition
        added.append(lamp_path_from_trajectory(trajectory.samples(joined.times_s.size - 1)))
    return robot, [lamp_path_from_trajectory(trajectory)], note, added


def _first_turn(trajectory: JointTrajectory) -> int | None:
    """The sample where the job first ends a part at rest and the base drives off (the lanes' first side's end)."""
    pi = trajectory.part_index
    ends = np.flatnonzero((pi[:-1] >= 0) & (pi[1:] < 0))
    for i in ends:
        base_leaves = not np.allclose(trajectory.Ts_world_base[i], trajectory.Ts_world_base[-1], atol=1e-6)
        if base_leaves and np.allclose(trajectory.qd[i], 0.0, atol=1e-6):
            return int(i)
    return None


def _added_paths(robot: RobotPlan | None, paths: list[LampPath], shadow: ShadowAddition) -> list[LampPath] | None:
    """The lamp path the shadow passes added to the job (from the old path's last sample on), or None."""
    if robot is None:
        same = len(shadow.paths) >= len(paths) and all(a is b for a, b in zip(shadow.paths, paths, strict=False))
        return shadow.paths[len(paths) :] if same else None
    if shadow.robot is None or len(paths) != 1 or len(shadow.paths) != 1:
        return None
    old, new = paths[0], shadow.paths[0]
    n = old.times_s.size
    if new.times_s.size < n or not np.array_equal(new.times_s[:n], old.times_s):
        return None
    if new.times_s.size == n:
        return []
    cut = slice(n - 1, None)
    return [LampPath(times_s=new.times_s[cut], positions_m=new.positions_m[cut], axes=new.axes[cut],
                     lamp_on=None if new.lamp_on is None else new.lamp_on[cut])]  # fmt: skip


class ShadowAddition(NamedTuple):
    """The job's plan with its shadow passes."""

    surface: SurfaceSamples
    """The real-surface samples, with the samples no reachable lamp pose lights marked ``unreachable``."""
    robot: RobotPlan | None
    paths: list[LampPath]
    notes: list[str]
    lamp_on_s: float
    """Lamp-on time of the shadow passes [s] (as executed by the robot when there is one)."""
    motions: tuple[tuple[JointTrajectory, _Stand, ShadowPass], ...] = ()
    """The passes the robot flies (timed arm motion, its base pose, the pass), in the order appended."""
    boxes: tuple[ObstacleBox, ...] = ()
    """The obstacles the passes and their lamp-off moves keep clear of."""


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
        reachable=None if robot is None else _within_reach(robot),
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
    if dropped:  # their samples again, without lines like theirs: another geometry may be flyable
        retry = _replan_unflown(lamp, surface, dose_j_per_m2, required_dose_j_per_m2, dropped, scene, region,
                                robot, boxes, finish=finish, short_margin=short_margin)  # fmt: skip
        if retry is not None:
            more, dropped, lost = retry
            unreachable |= lost
            motions = _in_floor_order([*motions, *more], _job_stands(robot), robot.trajectory.Ts_world_base[-1])
            notes.append(f"shadow passes: {len(more)} more pass(es) of other geometry for the samples of the ones"
                         " the arm cannot fly")  # fmt: skip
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
        notes, lamp_on, tuple(m for m in motions if all(m[2] is not b for b in blocked)), tuple(boxes),
    )  # fmt: skip


UNFLOWN_AXIS_RAD = np.deg2rad(20.0)
UNFLOWN_MID_M = 0.05
"""A re-planned pass avoids lines whose axis is within this of an unflyable pass's and whose middle is within
this of its middle [rad, m]."""


def _replan_unflown(
    lamp: Lamp,
    surface: SurfaceSamples,
    dose_j_per_m2: FloatArray,
    required_dose_j_per_m2: float,
    dropped: list[ShadowPass],
    scene: Scene,
    region: Region,
    robot: RobotPlan,
    boxes: list[ObstacleBox],
    *,
    finish: bool,
    short_margin: float,
) -> tuple[list[tuple[JointTrajectory, _Stand, ShadowPass]], list[ShadowPass], npt.NDArray[np.bool_]] | None:
    """Passes of other geometry for the samples of the passes the arm cannot fly, or None when none is found.

    Planned on the dose before this round (those samples may then get a little more than they need), among
    lines unlike the unflown ones (axis and middle). Returns the flown motions, the passes still unflyable and
    the samples no such line lights.
    """
    served = np.zeros(surface.count, dtype=bool)
    for p in dropped:
        served[p.served] = True
    dose = np.where(served, dose_j_per_m2, np.inf)  # only these samples are short
    failed = [(p.waypoints.positions_m.mean(axis=0), p.waypoints.axes[0]) for p in dropped]
    base = _within_reach(robot)

    def reachable(line_m: FloatArray, axis: FloatArray) -> bool:
        mid = line_m.mean(axis=0)
        like = any(np.linalg.norm(mid - m) < UNFLOWN_MID_M and float(axis @ a) > np.cos(UNFLOWN_AXIS_RAD)
                   for m, a in failed)  # fmt: skip
        return not like and base(line_m, axis)

    sp = plan_shadow_passes(
        lamp, surface, dose, required_dose_j_per_m2, occluder=scene.occluder, up=region.plane.normal, boxes=boxes,
        finish=finish, short_margin=short_margin, reachable=reachable,
    )  # fmt: skip
    if not sp.passes:
        return None
    more, still = _fly(sp.passes, robot, boxes)
    if not more:
        return None
    lost = sp.unreachable & served
    return more, still, lost


def _job_stands(robot: RobotPlan) -> list[FloatArray]:
    """The job's base poses (each part's, and where the job ends)."""
    return [p.T_world_base for p in robot.parts] + [robot.trajectory.Ts_world_base[-1]]


def _stand_candidates(stands: list[FloatArray], mid_m: FloatArray) -> list[tuple[tuple[int, int], FloatArray]]:
    """Base poses for a pass around mid_m: the job's, each also slid along its heading to beside the pass.

    A sweep's base drives along the table: the same line of floor, free of the table; slid in SLIDE_STEP_M
    steps so that neighbouring passes share a stand. Nearest first, keyed (stand, step).
    """
    cands = []
    for i, T in enumerate(stands):
        heading = T[:3, 0] / np.linalg.norm(T[:3, 0])
        for step in {0, round(float((mid_m - T[:3, 3]) @ heading) / SLIDE_STEP_M)}:
            slid = T.copy()
            slid[:3, 3] += heading * step * SLIDE_STEP_M
            cands.append(((i, step), slid))
    cands.sort(key=lambda c: float(np.linalg.norm(c[1][:2, 3] - mid_m[:2])))
    return cands


def _holds(ik: LampIk, T_world_base: FloatArray, positions_m: FloatArray, axis: FloatArray) -> bool:
    """The IK's quick test: whether a base pose could hold the lamp at each position along ``axis`` (world)."""
    R, t = T_world_base[:3, :3], T_world_base[:3, 3]
    a_b = R.T @ axis
    return not any(ik.beyond_reach(R.T @ (p - t), a_b) for p in positions_m)


def _same_line(T_a: FloatArray, T_b: FloatArray, lateral_m: float) -> bool:
    """Whether two base poses share a heading (within 1°, either way) and a line of floor within lateral_m."""
    h = T_a[:2, 0] / np.linalg.norm(T_a[:2, 0])
    hb = T_b[:2, 0] / np.linalg.norm(T_b[:2, 0])
    off = T_b[:2, 3] - T_a[:2, 3]
    return abs(float(h @ hb)) > np.cos(np.deg2rad(1.0)) and abs(float(off @ np.array([-h[1], h[0]]))) < lateral_m


def _within_reach(robot: RobotPlan) -> Callable[[FloatArray, FloatArray], bool]:
    """Whether some stand of the job holds the lamp at both ends of a line with an axis within the arm's length.

    The IK's own quick test (the wrist centre within the stretched arm of some shoulder position), so that
    the planner picks among lines the arm can fly (the demo's first plan drew 6 of 14 passes out of reach).
    """
    from app.robot.fetch import lamp_ik

    ik, stands = lamp_ik(), _job_stands(robot)

    def reachable(line_m: FloatArray, axis: FloatArray) -> bool:
        return any(_holds(ik, T, line_m, axis) for _, T in _stand_candidates(stands, line_m.mean(axis=0)))

    return reachable


class _Stand:
    """A base pose's lamp IK with the box check, and the check itself (built once per pose)."""

    def __init__(self, T_world_base: FloatArray, boxes: list[ObstacleBox]) -> None:
        from app.robot.base_placement import make_box_collision_checker
        from app.robot.fetch import kinematics, lamp_ik
        from app.robot.ik import LampIk

        self.T_world_base = T_world_base
        self.in_collision = make_box_collision_checker(lamp_ik(), boxes, T_world_base) if boxes else (lambda q: False)
        self.ik = LampIk(kinematics(), collision=self.in_collision) if boxes else lamp_ik()
        self._collision = self.in_collision if boxes else None
        self._ik_fixed_torso: LampIk | None = None

    @property
    def ik_fixed_torso(self) -> LampIk:
        """The same IK with the torso held along a path at its first waypoint's height (the arm alone moves)."""
        from app.robot.fetch import kinematics
        from app.robot.ik import IkParams, LampIk

        if self._ik_fixed_torso is None:
            params = IkParams(lock_torso_on_path=True)
            self._ik_fixed_torso = LampIk(kinematics(), params=params, collision=self._collision)
        return self._ik_fixed_torso


def _fly(
    passes: tuple[ShadowPass, ...], robot: RobotPlan, boxes: list[ObstacleBox]
) -> tuple[list[tuple[JointTrajectory, _Stand, ShadowPass]], list[ShadowPass]]:
    """Each pass's timed arm motion from the nearest base pose of the job that can fly it (swept-sphere checked)."""
    from app.robot.fetch import lamp_ik
    from app.robot.lamp_timing import time_lamp_path

    stands = _job_stands(robot)
    built: dict[tuple[int, int], _Stand] = {}
    flown, dropped = [], []
    quick = lamp_ik()
    for p in passes:
        best: tuple[float, tuple[int, int], JointTrajectory] | None = None
        slow_s = SLOW_PASS_FACTOR * p.duration_s + SLOW_PASS_RAMPS_S
        tried_after_slow = 0
        for key, T in _stand_candidates(stands, p.waypoints.positions_m.mean(axis=0)):
            raise_if_cancelled()  # IK from each stand: seconds in all
            if best is not None and tried_after_slow >= SLOW_PASS_MORE_STANDS:
                break
            if not _holds(quick, T, p.waypoints.positions_m, p.waypoints.axes[0]):
                continue  # this stand cannot hold the lamp there (a full solve would fail, slowly)
            if key not in built:
                built[key] = _Stand(T, boxes)
            tried_after_slow += best is not None
            fast = False
            for ik in (built[key].ik, built[key].ik_fixed_torso):  # the torso held when the arm alone is slow
                try:
                    traj = time_lamp_path(ik, p.waypoints, T, fail_fast=True).trajectory  # type: ignore[arg-type]
                except UnreachableError:
                    break  # not from this stand (the held torso reaches less)
                duration_s = float(traj.times_s[-1] - traj.times_s[0])
                if best is None or duration_s < best[0]:
                    best = (duration_s, key, traj)
                fast = duration_s <= slow_s
                if fast:
                    break
            if fast:
                break  # the arm holds the pass's speed from here: no other stand can do much better
        if best is None:
            dropped.append(p)
        else:
            flown.append((best[1], best[2], built[best[1]], p))
    motions = [(m, st, p) for _, m, st, p in flown]
    return _in_floor_order(motions, stands, robot.trajectory.Ts_world_base[-1]), dropped


def _in_floor_order(
    motions: list[tuple[JointTrajectory, _Stand, ShadowPass]], stands: list[FloatArray], T_here: FloatArray
) -> list[tuple[JointTrajectory, _Stand, ShadowPass]]:
    """One drive along each line of floor, starting with the line the base stands on (T_here), from there."""
    here_line, here_s = _floor_order(T_here, stands)

    def order(m: tuple[JointTrajectory, _Stand, ShadowPass]) -> tuple[int, int, float]:
        line, s = _floor_order(m[1].T_world_base, stands)
        return (0, line, abs(s - here_s)) if line == here_line else (1, line, s)

    return sorted(motions, key=order)


def _floor_order(T_world_base: FloatArray, stands: list[FloatArray]) -> tuple[int, float]:
    """(line of floor, place along it) of a base pose: the first job stand whose heading and line it shares.

    Stands slid from different job poses onto the same line (the sweep's start and end on one side) sort
    together, in one direction along it, so the base drives each side once instead of back and forth.
    """
    for i, S in enumerate(stands):
        if _same_line(S, T_world_base, 0.05):
            return i, float(T_world_base[:2, 3] @ (S[:2, 0] / np.linalg.norm(S[:2, 0])))
    return len(stands), 0.0


SLOW_PASS_FACTOR = 3.0
SLOW_PASS_RAMPS_S = 2.0
SLOW_PASS_MORE_STANDS = 2
"""A pass the arm flies from a stand in more than this factor × its planned lamp-on time + this [s] (a joint's
velocity limit caps its speed there: near a singular pose the slow torso follows the lamp; on the demo one
pass took 36 s for 1.5 s) is tried with the torso held, and from up to this many more stands that can hold
it (each a full IK and timing), and flown from the fastest. The ramps from and to rest are not slowness."""

SLIDE_CHECK_M = 0.01
"""A slide's arm pose is collision checked every this far along the drive [m]."""

SLIDE_MAX_M = 1.5
"""Base moves along the same line of floor up to this long are driven without tucking the arm [m]."""


def _slide(
    q_from: FloatArray, T_from: FloatArray, T_to: FloatArray, boxes: list[ObstacleBox], stand: _Stand | None
) -> tuple[list[JointTrajectory], FloatArray] | None:
    """A short drive along the base's own heading without tucking: (legs, the arm's pose), or None.

    The arm stays where the pass left it when it clears the obstacles all along the drive (checked every
    SLIDE_CHECK_M, as the lanes hold the arm out over the table while the base drives); else it is raised to
    its initial pose first (that move checked like every lamp-off move, the raised arm every SLIDE_CHECK_M).
    None when the move is not such a slide or both hit.
    """
    from app.robot.base_placement import make_box_collision_checker
    from app.robot.checked_transfer import checked_transfer
    from app.robot.fetch import kinematics, lamp_ik
    from app.robot.kinematics import INITIAL_POSE
    from app.robot.transfers import base_drive

    d = T_to[:2, 3] - T_from[:2, 3]
    same_heading = float(T_from[:2, 0] @ T_to[:2, 0]) > 0.0  # a slide keeps the heading (not a U-turn's)
    if not (same_heading and _same_line(T_from, T_to, 0.01)) or np.linalg.norm(d) > SLIDE_MAX_M:
        return None
    ik = lamp_ik()
    along = np.linspace(0.0, 1.0, max(2, int(np.ceil(np.linalg.norm(d) / SLIDE_CHECK_M)) + 1))

    def clear(q: FloatArray) -> bool:
        for t in along:
            T = T_from.copy()
            T[:2, 3] += t * d
            if boxes and make_box_collision_checker(ik, boxes, T)(q):
                return False
        return True

    if clear(q_from):
        return [base_drive(q_from, T_from, T_to)], q_from
    up = np.asarray(INITIAL_POSE, dtype=np.float64)
    if not clear(up):
        return None
    prev = stand if stand is not None else _Stand(T_from, boxes)
    try:
        raise_arm = checked_transfer(q_from, up, T_from, velocity_limit=kinematics().velocity_limit, ik=prev.ik,
                                     in_collision=prev.in_collision, part_index=-1, lift_to=False)  # fmt: skip
    except UnreachableError:
        return None
    return [raise_arm, base_drive(up, T_from, T_to)], up


def _lamp_off_legs(
    q_prev: FloatArray,
    T_prev: FloatArray,
    stand_prev: _Stand | None,
    q_to: FloatArray,
    stand_to: _Stand,
    boxes: list[ObstacleBox],
    *,
    part_index: int,
) -> list[JointTrajectory]:
    """The lamp-off moves from (q_prev, T_prev) to q_to at stand_to's base pose, every arm move checked.

    A slide with the arm raised, or tuck, drive and untuck. Raises UnreachableError when no checked move gets
    there.
    """
    from app.robot.base_route import base_route
    from app.robot.checked_transfer import checked_transfer
    from app.robot.fetch import kinematics
    from app.robot.kinematics import INITIAL_POSE, TUCK_POSE
    from app.robot.transfers import base_drive

    vlim = kinematics().velocity_limit
    T0 = stand_to.T_world_base
    legs = []
    q_at = q_prev
    moves = not np.allclose(T0, T_prev, atol=1e-6)
    slide = _slide(q_prev, T_prev, T0, boxes, stand_prev) if moves else None
    if slide is not None:
        legs += slide[0]
        q_at = slide[1]
    elif moves:
        prev = stand_prev if stand_prev is not None else _Stand(T_prev, boxes)
        legs.append(checked_transfer(q_prev, TUCK_POSE, T_prev, velocity_limit=vlim, ik=prev.ik,
                                     in_collision=prev.in_collision, part_index=-1, lift_to=False,
                                     vias=(INITIAL_POSE,)))  # fmt: skip
        route = base_route(T_prev, T0, boxes)
        via = [b[:2, 3] for _, b in route[:-1]]
        legs.append(base_drive(TUCK_POSE, T_prev, T0, via_xy_m=np.array(via) if via else None))
        q_at = np.asarray(TUCK_POSE, dtype=np.float64)
    legs.append(checked_transfer(q_at, q_to, T0, velocity_limit=vlim, ik=stand_to.ik,
                                 in_collision=stand_to.in_collision, part_index=part_index,
                                 vias=(INITIAL_POSE,)))  # fmt: skip
    return legs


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
    from app.robot.trajectory import JointTrajectory, hold

    out = [trajectory]
    dropped: list[ShadowPass] = []
    q_prev, T_prev = trajectory.q[-1], trajectory.Ts_world_base[-1]
    stand_prev: _Stand | None = None
    k = first_index
    for tr, stand, sp in motions:
        try:
            legs = _lamp_off_legs(q_prev, T_prev, stand_prev, tr.q[0], stand, boxes, part_index=k)
        except UnreachableError:
            dropped.append(sp)
            continue
        out += legs
        out.append(hold(tr.q[0], tr.Ts_world_base[0], SETTLE_S, part_index=k))
        out.append(dataclasses.replace(tr, part_index=np.full(tr.times_s.size, k)))
        q_prev, T_prev, stand_prev = tr.q[-1], tr.Ts_world_base[-1], stand
        k += 1
    return JointTrajectory.concatenate(out), dropped
