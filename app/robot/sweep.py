"""Drive-along sweeps: the base drives each lane while the arm holds the lamp out over the surface.

A table longer than the arm's reach is covered by one global lane layout (``plan_coverage`` on the whole
region, lanes along its longest direction) instead of many small parts with a base pose each:

* the base stands beside the table at a fixed stand-off, facing along the lanes, on one side or both
  (each lane goes to the side that reaches it with the shorter sideways reach);
* along a lane the arm is still (one IK solution per lane: the lamp at a fixed offset from the base)
  and the base drives the lamp at the lane's speed (Cartesian timing with the base's acceleration);
* at a lane's end the base stops and the arm moves the lamp across to the next lane (a jerk-limited
  joint move, lamp on), and the base drives the next lane back (a differential drive reverses);
* between the sides the arm tucks and the base drives around the table.

Lanes are unbroken across the table, so there are no seams between parts, and there are at most two
stand-offs instead of one base pose per arm's reach.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError, UnreachableError
from app.geometry import planar_pose
from app.lamp_path import LampWaypoints
from app.planning.coverage import CoveragePlan, Lane
from app.planning.region import Region
from app.planning.timing import time_waypoints
from app.robot.ik import IkResult, LampIk
from app.robot.trajectory import JointTrajectory
from app.robot.transfers import transfer

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepParams:
    """Settings of drive-along sweeps."""

    base_radius_m: float = 0.33
    """Radius of the base's footprint (Fetch: 0.28 m) plus a margin [m]."""
    clearance_m: float = 0.04
    """Gap between the base's footprint and the table's edge [m]."""
    max_reach_m: float = 0.68
    """Farthest sideways lamp offset from the base centre a lane may need (the arm reaches ~0.70 m with the
    lamp pointing down 0.3 m above a 0.72 m table) [m]."""
    lamp_forward_m: tuple[float, ...] = (0.15, 0.0, 0.3, -0.1)
    """Forward offsets of the lamp from the base centre to try, in order [m]."""
    base_accel_m_per_s2: float = 0.35
    """Base acceleration along a lane [m/s²]: acc_lim_x of the Fetch's navigation profile."""
    base_max_speed_m_per_s: float = 0.5
    """Fastest base speed along a lane [m/s] (Fetch's base is rated to 1 m/s)."""
    collision_step_m: float = 0.05
    """Arm-vs-obstacle checks along a lane every this far [m]."""

    def __post_init__(self) -> None:
        positive = ("base_radius_m", "max_reach_m", "base_accel_m_per_s2", "base_max_speed_m_per_s", "collision_step_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise InputError(f"SweepParams.{name} = {getattr(self, name)}; must be > 0")
        if self.clearance_m < 0:
            raise InputError(f"SweepParams.clearance_m = {self.clearance_m}; must be ≥ 0")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepSide:
    """The lanes driven from one side of the table."""

    lanes: tuple[Lane, ...]
    """This side's lanes in driving order (plane frame)."""
    heading_sign: float
    """+1: the base faces +u (lanes on its left at larger v); −1: it faces −u."""
    base_v_m: float
    """The base line's v coordinate in the region's plane frame [m]."""
    lamp_forward_m: float
    """Forward offset of the lamp from the base centre [m]."""
    ik: IkResult
    """IK of the lanes: ``ik.q[j]`` is the arm configuration held along lane j."""
    trajectory: JointTrajectory
    """Lanes and the arm's moves between them (lamp on throughout), starting and ending at rest."""
    waypoints: LampWaypoints
    """The lamp's lanes with run-ups, as driven (world frame)."""
    T_world_base_start: FloatArray


@dataclasses.dataclass(frozen=True, kw_only=True)
class SideChecks:
    """What a side's lanes are checked and timed against."""

    in_collision_at: Callable[[FloatArray, FloatArray], bool]
    """in_collision(q, T_world_base) of the arm against the obstacles."""
    floor_free: Callable[[float, float], bool] | None
    """floor_free(x, y) of the world model, or None."""
    velocity_limit: FloatArray
    """Joint velocity limits for the lane changes."""
    params: SweepParams
    part_index: int
    """Index of this side in the job's parts."""


def _yaw_of(direction: FloatArray) -> float:
    return math.atan2(float(direction[1]), float(direction[0]))


def _table_v_extent(region: Region, boxes: Sequence[object]) -> tuple[float, float]:
    """(v_lo, v_hi) of the supporting table (the first box, if any) or of the region, in the plane frame."""
    uv = region.polygon_uv_m
    v_lo, v_hi = float(np.min(uv[:, 1])), float(np.max(uv[:, 1]))
    if boxes:
        b = boxes[0]
        c, s = np.asarray(b.center_m), np.asarray(b.size_m)  # type: ignore[attr-defined]
        top = c[2] + s[2] / 2
        corners = np.array([[c[0] + dx * s[0] / 2, c[1] + dy * s[1] / 2, top] for dx in (-1, 1) for dy in (-1, 1)])
        v = region.plane.to_plane(corners)[:, 1]
        if v.min() <= v_lo + 1e-3 and v.max() >= v_hi - 1e-3:  # the box really is under the region
            v_lo, v_hi = float(v.min()), float(v.max())
    return v_lo, v_hi


def _lane_runs(lanes: Sequence[Lane], run_up_m: float, first_forward: bool) -> list[tuple[Lane, float, float]]:
    """(lane, u_from, u_to) with run-ups, alternating direction (boustrophedon), in the given order."""
    out = []
    for i, lane in enumerate(lanes):
        fwd = (i % 2 == 0) == first_forward
        a, b = (lane.u_start_m, lane.u_end_m) if fwd else (lane.u_end_m, lane.u_start_m)
        sgn = 1.0 if fwd else -1.0
        out.append((lane, a - sgn * run_up_m, b + sgn * run_up_m))
    return out


def plan_side(
    region: Region,
    coverage: CoveragePlan,
    lanes: Sequence[Lane],
    *,
    heading_sign: float,
    base_v_m: float,
    ik: LampIk,
    checks: SideChecks,
) -> SweepSide:
    """IK, collision checks and timing of one side's lanes.

    Args:
        region: The whole region (its plane frame's u axis is the lane direction).
        coverage: The whole region's coverage plan (run-up, speeds).
        lanes: This side's lanes, nearest to the base first.
        heading_sign: +1: the base faces +u; −1: it faces −u (the lanes are on its left either way).
        base_v_m: The base line's v coordinate [m].
        ik: The lamp IK (without collision checks: those run along the lane, ``checks.in_collision_at``).
        checks: Obstacles, floor, joint limits, settings.

    Raises:
        UnreachableError: No lamp offset lets the arm hold every lane collision-free, or the base's
            path beside the table is not free floor.
    """
    plane = region.plane
    params = checks.params
    R = plane.T_world_plane[:3, :3]
    u_dir, n = R[:, 0], R[:, 2]
    if float(n[2]) < math.cos(math.radians(5.0)):
        raise UnreachableError(
            f"drive-along sweeps need a level surface (normal within 5° of vertical); this one is tilted"
            f" {math.degrees(math.acos(max(-1.0, min(1.0, float(n[2]))))):.0f}°"
        )
    heading = heading_sign * u_dir
    heading = heading - heading[2] * np.array([0.0, 0.0, 1.0])
    heading /= np.linalg.norm(heading)
    yaw = _yaw_of(heading)
    left = np.array([-heading[1], heading[0], 0.0])
    # Lamp targets in the base frame, one per lane: sideways reach = distance from the base line.
    axis_b = np.array([0.0, 0.0, -1.0])
    reasons: list[str] = []
    for fwd in params.lamp_forward_m:
        runs = _lane_runs(lanes, coverage.run_up_m, first_forward=heading_sign > 0)
        targets = []
        for lane, u_from, u_to in runs:
            p_w = plane.to_world([[0.5 * (u_from + u_to), lane.v_m, lane.lamp_height_m]])[0]
            base_w = plane.to_world([[0.5 * (u_from + u_to), base_v_m, 0.0]])[0]
            lateral = float((p_w - base_w) @ left)
            targets.append([fwd, lateral, float(p_w[2])])
        P_b = np.array(targets)
        if np.max(np.abs(P_b[:, 1])) > params.max_reach_m + 1e-9:
            raise UnreachableError(
                f"a lane is {np.max(np.abs(P_b[:, 1])):.2f} m sideways from the base line, beyond the arm's"
                f" {params.max_reach_m:.2f} m"
            )
        res = ik.solve_path(P_b, np.tile(axis_b, (len(P_b), 1)))
        if not res.success.all():
            reasons.append(f"lamp {fwd:+.2f} m ahead: {res.summary()}")
            continue
        try:
            return _time_side(
                region, runs, res, fwd=fwd, yaw=yaw, heading=heading, left=left, base_v_m=base_v_m, checks=checks
            )
        except UnreachableError as exc:
            reasons.append(f"lamp {fwd:+.2f} m ahead: {exc}")
    raise UnreachableError("no arm posture holds this side's lanes: " + "; ".join(reasons))


def _time_side(  # noqa: PLR0915 - one lane after the other: IK pose, timing, checks
    region: Region,
    runs: list[tuple[Lane, float, float]],
    ik_res: IkResult,
    *,
    fwd: float,
    yaw: float,
    heading: FloatArray,
    left: FloatArray,
    base_v_m: float,
    checks: SideChecks,
) -> SweepSide:
    from app.robot.fetch import kinematics
    from app.robot.kinematics import LAMP_FRAME

    kin = kinematics()
    plane = region.plane
    params, in_collision_at, floor_free = checks.params, checks.in_collision_at, checks.floor_free
    pts_all: list[FloatArray] = []
    spd_all: list[float] = []
    surf_all: list[bool] = []
    T_start = None
    u_prev: float | None = None
    strokes: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    for j, (lane, u_from, u_to) in enumerate(runs):
        q = ik_res.q[j]
        T_bl = kin.fk(q, LAMP_FRAME)
        lamp_b = T_bl[:3, 3]
        a, b = (lane.u_start_m, lane.u_end_m) if u_to > u_from else (lane.u_end_m, lane.u_start_m)
        v_lane = min(lane.speed_m_per_s, params.base_max_speed_m_per_s)
        mid_us, mid_v = lane.stops(a, b)  # slower stretches over objects, if any
        us = [u_from, *mid_us, u_to]
        seg_v = [v_lane, *(min(v, params.base_max_speed_m_per_s) for v in mid_v), v_lane]
        on = [False, *([True] * len(mid_v)), False]
        if abs(u_from - a) < 1e-9 and abs(u_to - b) < 1e-9:  # lanes that brake on the surface: no run-ups
            us, seg_v, on = us[1:-1], seg_v[1:-1], on[1:-1]
        if u_prev is not None and abs(u_prev - u_from) > 1e-3:
            # This lane starts elsewhere along the table than the last one ended (a non-rectangular
            # region): the base first drives there on the new lane's line, lamp on (it only adds dose).
            us, seg_v, on = [u_prev, *us], [v_lane, *seg_v], [False, *on]
        P = plane.to_world(np.column_stack([us, np.full(len(us), lane.v_m), np.full(len(us), lane.lamp_height_m)]))
        wp = LampWaypoints(
            positions_m=P, axes=np.tile(-plane.normal, (len(us), 1)), speed_m_per_s=np.array(seg_v),
            on_surface=np.array(on),
        )  # fmt: skip
        u_prev = u_to
        path = time_waypoints(wp, accel_m_per_s2=params.base_accel_m_per_s2, sample_dt_s=0.01)
        # Base pose per sample: the lamp is rigidly offset from the base along the lane.
        base_xy = path.positions_m - (planar_pose(0.0, 0.0, yaw)[:3, :3] @ lamp_b)[None, :]
        Ts = np.array([planar_pose(float(x), float(y), yaw) for x, y in base_xy[:, :2]])
        # The base line really is where the lamp's lateral reach was solved for.
        line_w = plane.to_world([[0.0, base_v_m, 0.0]])[0]
        drift = float(np.max(np.abs((base_xy[:, :2] - line_w[:2]) @ left[:2])))
        if drift > 0.03:
            raise UnreachableError(f"the base would leave its line beside the table by {drift:.2f} m")
        step = max(1, int(params.collision_step_m / max(v_lane * 0.01, 1e-4)))
        for k in range(0, len(Ts), step):
            if in_collision_at(q, Ts[k]):
                raise UnreachableError(f"the arm hits an obstacle on lane {j + 1} (lamp {fwd:+.2f} m ahead)")
        if floor_free is not None:
            for k in range(0, len(Ts), step):
                x, y = Ts[k][0, 3], Ts[k][1, 3]
                for off in (0.0, params.base_radius_m - 0.05, -(params.base_radius_m - 0.05)):
                    fx, fy = x + off * left[0], y + off * left[1]
                    if not floor_free(float(fx), float(fy)):
                        raise UnreachableError(
                            f"the base's path beside lane {j + 1} is not free floor at ({fx:.2f}, {fy:.2f}) m"
                        )
        if T_start is None:
            T_start = Ts[0]
        strokes.append((path.times_s - path.times_s[0], base_xy[:, :2], q))
        if pts_all:
            spd_all.append(float(min(r[0].speed_m_per_s for r in runs)))
            surf_all.append(False)
        pts_all.extend(P)
        spd_all.extend(seg_v)
        surf_all.extend(on)
    assert T_start is not None
    trajectory = _blend_side(strokes, yaw, float(T_start[2, 3]), checks.velocity_limit, checks.part_index)
    P_all = np.array(pts_all)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(P_all, axis=0), axis=1) > 1e-9])
    waypoints = LampWaypoints(
        positions_m=P_all[keep], axes=np.tile(-plane.normal, (int(keep.sum()), 1)),
        speed_m_per_s=np.array(spd_all)[keep[1:]], on_surface=np.array(surf_all)[keep[1:]],
    )  # fmt: skip
    return SweepSide(
        # The lanes as driven: the base's speed cap applies.
        lanes=tuple(
            dataclasses.replace(r[0], speed_m_per_s=min(r[0].speed_m_per_s, params.base_max_speed_m_per_s))
            for r in runs
        ),
        heading_sign=1.0 if float(heading @ plane.T_world_plane[:3, 0]) > 0 else -1.0,
        base_v_m=base_v_m, lamp_forward_m=fwd, ik=ik_res,
        trajectory=trajectory, waypoints=waypoints, T_world_base_start=T_start,
    )  # fmt: skip


def assign_sides(
    region: Region, lanes: Sequence[Lane], boxes: Sequence[object], params: SweepParams
) -> list[tuple[float, float, list[Lane]]]:
    """[(heading_sign, base_v_m, lanes)] per side, lanes in driving order (nearest the base first).

    One side when it reaches every lane; otherwise each lane goes to the side nearer to it.

    Raises:
        UnreachableError: Some lane is beyond the arm's reach from both sides.
    """
    v_lo, v_hi = _table_v_extent(region, boxes)
    stand = params.base_radius_m + params.clearance_m
    v_a, v_b = v_lo - stand, v_hi + stand
    vs = sorted({round(lane.v_m, 9) for lane in lanes})
    by_v = {v: [ln for ln in lanes if abs(ln.v_m - v) < 1e-9] for v in vs}
    reach_a = [v - v_a for v in vs]
    reach_b = [v_b - v for v in vs]
    if max(reach_a) <= params.max_reach_m:
        return [(1.0, v_a, [ln for v in vs for ln in by_v[v]])]
    if max(reach_b) <= params.max_reach_m:
        return [(-1.0, v_b, [ln for v in vs[::-1] for ln in by_v[v]])]
    side_a = [v for v, ra, rb in zip(vs, reach_a, reach_b, strict=True) if ra <= rb]
    side_b = [v for v in vs if v not in side_a]
    for v in vs:
        if min(v - v_a, v_b - v) > params.max_reach_m:
            raise UnreachableError(
                f"the lane {v - v_lo:.2f} m in from the table's edge is {min(v - v_a, v_b - v):.2f} m from both"
                f" sides' base lines, beyond the arm's {params.max_reach_m:.2f} m: the table is too deep to sweep"
            )
    out = []
    if side_a:
        out.append((1.0, v_a, [ln for v in side_a for ln in by_v[v]]))
    if side_b:
        out.append((-1.0, v_b, [ln for v in side_b[::-1] for ln in by_v[v]]))
    return out


HOP_BEFORE_STOP = 0.5
"""Fraction of a lane change that runs while the base still brakes at the end of a lane's run-up."""
HOP_INTO_NEXT = 0.25
"""Fraction of a lane change that runs after the base has set off on the next lane.

Rule: small enough that the lamp is on the next lane's line before the base has left its run-up, so the lane
ends keep ≥ D_req in the executed (lagging) motion; any overlap saves lamp-on time over none. With lanes that
brake on the surface (no run-ups), on the demo table: 0.15 → lamp-on 64.9 s, executed minimum at the lane ends
104 J/m²; 0.35 → 63.5 s, 97; 0.5 → 62.5 s, 87 (D_req 79.7, planned 83.7); but on bench_planning's bare 1.0 x 0.6 m
table 0.35 left its lane ends at 81.0 (below the planned 83.7), 0.25 and 0.15 at ≥ 84.0: 0.25.
``tests/test_sweep.py`` (``test_small_patch_lane_ends_are_dosed``, ``test_demo_table_executed_sweep_passes``)
executes the sweeps on the lagging simulator and checks it; ``bench/bench_ik.py`` measures the lamp-on time."""


def _blend_side(
    strokes: list[tuple[FloatArray, FloatArray, FloatArray]],
    yaw_rad: float,
    z_m: float,
    velocity_limit: FloatArray,
    part_index: int,
    dt_s: float = 0.01,
) -> JointTrajectory:
    """One side's trajectory: the base's lane strokes, with the arm's lane changes overlapping the base's stops.

    Each lane change (a jerk-limited joint move of duration T_h) starts ``HOP_BEFORE_STOP``·T_h before the
    base stops at the end of a lane's run-up (in the last half of the braking the base covers only
    a·(T_h/2)²/2 ≈ 3 cm, so the lamp leaves the lane's line at the far end of the run-up) and ends
    ``HOP_INTO_NEXT``·T_h after it sets off on the next (the base waits for the rest).

    Args:
        strokes: Per lane (times from 0 [s], base xy per sample (n, 2) [m], arm configuration (8,)).
        yaw_rad: The base's heading along the side [rad].
        z_m: The base frame's height [m].
        velocity_limit: Joint velocity limits for the lane changes.
        part_index: Index of this side in the job's parts.
        dt_s: Sample period [s].
    """
    starts: list[float] = []
    hops: list[tuple[float, JointTrajectory]] = []
    t = 0.0
    for j, (ts, _, q) in enumerate(strokes):
        starts.append(t)
        d_j = float(ts[-1])
        if j + 1 < len(strokes):
            hop = transfer(q, strokes[j + 1][2], np.eye(4), velocity_limit=velocity_limit)
            t_h = hop.duration_s
            d_next = float(strokes[j + 1][0][-1])
            before = min(HOP_BEFORE_STOP * t_h, d_j / 2)
            after = min(HOP_INTO_NEXT * t_h, d_next / 2)
            h0 = t + d_j - before
            hops.append((h0, hop))
            t = h0 + t_h - after
        else:
            t += d_j
    times = np.arange(0.0, t + dt_s / 2, dt_s)
    n = times.size
    xy = np.zeros((n, 2))
    q_all = np.zeros((n, 8))
    for j, (ts, bxy, q) in enumerate(strokes):
        s0 = starts[j]
        s1 = starts[j + 1] if j + 1 < len(strokes) else np.inf
        sel = (times >= s0 - 1e-9) & (times < s1 - 1e-9)
        tl = np.clip(times[sel] - s0, 0.0, ts[-1])
        xy[sel, 0] = np.interp(tl, ts, bxy[:, 0])
        xy[sel, 1] = np.interp(tl, ts, bxy[:, 1])
        q_all[sel] = q
    for h0, hop in hops:
        sel = (times >= h0) & (times <= h0 + hop.duration_s)
        th = times[sel] - h0
        q_all[sel] = np.column_stack([np.interp(th, hop.times_s, hop.q[:, k]) for k in range(8)])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    Ts = np.tile(np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, z_m], [0.0, 0.0, 0.0, 1.0]]), (n, 1, 1))
    Ts[:, 0, 3], Ts[:, 1, 3] = xy[:, 0], xy[:, 1]
    qd = np.asarray(np.gradient(q_all, times, axis=0)) if n > 1 else np.zeros_like(q_all)
    speed = np.r_[np.linalg.norm(np.diff(xy, axis=0), axis=1) / dt_s, 0.0] if n > 1 else np.zeros(n)
    return JointTrajectory(
        times_s=times, q=q_all, qd=qd, Ts_world_base=Ts, lamp_on=np.ones(n, dtype=bool), lamp_speed_m_per_s=speed,
        part_index=np.full(n, part_index),
    )  # fmt: skip
