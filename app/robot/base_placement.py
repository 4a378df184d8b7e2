"""Base placement: split a table-top region into parts, each reachable from one base pose on free floor."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import shapely
from shapely.geometry import Point, Polygon, box
from shapely.geometry.base import BaseGeometry

from app.exceptions import InputError, UnreachableError
from app.geometry import planar_pose
from app.robot.ik import LampIk
from app.world.obstacles import ObstacleBox

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class BasePart:
    """One part of the region and the base pose that reaches it."""

    T_world_base: FloatArray
    """Base pose on the floor, 4x4."""
    polygon_world_m: FloatArray
    """The sub-polygon this part covers, on the region's plane, shape (K, 3) [m], world frame."""
    lane_direction_world: FloatArray
    """Lane direction the reach was checked for (the base's y axis), shape (3,): plan this part's lanes along it."""
    area_m2: float
    verified: object | None = None
    """What the placement's ``check_part`` returned for this part (e.g. its timed arm motion), if it ran."""


def make_box_collision_checker(
    ik: LampIk, boxes_world: Sequence[ObstacleBox], T_world_base: FloatArray, *, link_radius_m: float = 0.06
) -> Callable[[FloatArray], bool]:
    """in_collision(q) for LampIk: spheres along the arm (joint centres, link midpoints, lamp) against boxes.

    A conservative swept-sphere test (radius link_radius_m) of the links from the shoulder lift outwards.
    """
    T = np.linalg.inv(np.asarray(T_world_base, dtype=np.float64))
    lo = [T[:3, :3] @ b.center_m + T[:3, 3] for b in boxes_world]  # box centres in the base frame
    R = T[:3, :3]
    model, data = ik.model, ik.data
    first = model.getJointId("shoulder_lift_joint")
    lamp_fid = ik.fid

    def in_collision(q: FloatArray) -> bool:
        pin.forwardKinematics(model, data, ik._pin_q(np.asarray(q, float)))
        pts = [data.oMi[j].translation for j in range(first, model.njoints)]
        pts += [0.5 * (pts[k] + pts[k + 1]) for k in range(len(pts) - 1)]
        T_l = pin.updateFramePlacement(model, data, lamp_fid)
        pts += [T_l.translation, T_l.translation - 0.075 * T_l.rotation[:, 2]]
        P = np.array(pts)
        for c, b in zip(lo, boxes_world, strict=True):
            local = (P - c) @ R  # world-aligned box: rotate base-frame offsets back into the world axes
            if np.any(np.all(np.abs(local) <= 0.5 * b.size_m + link_radius_m, axis=1)):
                return True
        return False

    return in_collision


class ReachMap:
    """Where the lamp reaches, pointing straight down at one height, on a grid in the base frame."""

    def __init__(self, ik: LampIk, lamp_z_m: float, *, step_m: float = 0.02) -> None:
        """Sweep IK over x ∈ [0, 1], y ∈ [0, 0.9] (mirrored for y < 0: the Fetch arm is symmetric)."""
        quick = LampIk(ik.kin, params=dataclasses.replace(ik.params, n_random_seeds=3, cold_iterations=80))
        self.step_m = step_m
        self.lamp_z_m = lamp_z_m
        self.xs = np.arange(0.0, 1.0 + 1e-9, step_m)
        ys = np.arange(0.0, 0.9 + 1e-9, step_m)
        ok = np.zeros((self.xs.size, ys.size), dtype=bool)
        down = np.array([0.0, 0.0, -1.0])
        for i, x in enumerate(self.xs):
            q_prev = None
            for j, y in enumerate(ys):
                q, r, _, _ = quick.solve_one([x, y, lamp_z_m], down, q_prev, cold=q_prev is None)
                ok[i, j] = r == "ok"
                q_prev = q if r == "ok" else None
        self.ys = np.concatenate([-ys[:0:-1], ys])
        self.ok = np.concatenate([ok[:, :0:-1], ok], axis=1)
        # Half-width of the contiguous reachable interval around y = 0, per row (the last reached sample).
        half = np.zeros(self.xs.size)
        for i in range(self.xs.size):
            row = ok[i]
            if row[0]:
                stop = np.flatnonzero(~row)
                half[i] = ys[(stop[0] if stop.size else row.size) - 1]
        self.half_width_m = half

    def lateral_half_width(self, x_from_m: float, x_to_m: float) -> float:
        """Largest h such that every sample with x in [x_from, x_to] and |y| ≤ h is reached [m] (0 if none).

        The grid rows bracketing the interval count too, so a band between two rows is judged by both.
        """
        if x_from_m < self.xs[0] or x_to_m > self.xs[-1]:
            return 0.0
        i0 = int(np.floor((x_from_m - self.xs[0]) / self.step_m + 1e-9))
        i1 = int(np.ceil((x_to_m - self.xs[0]) / self.step_m - 1e-9))
        return float(self.half_width_m[i0 : i1 + 1].min())


@functools.lru_cache(maxsize=8)
def reach_map(ik: LampIk, lamp_z_m: float, step_m: float = 0.02) -> ReachMap:
    """The (cached) reach map of an IK solver at one lamp height (z rounded to 1 mm by the caller)."""
    return ReachMap(ik, lamp_z_m, step_m=step_m)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Row:
    """A strip of the region along one side of its bounding rectangle, served from bases beside that side."""

    side: int
    corner_m: FloatArray
    """Where the side starts (x, y) [m]."""
    tangent: FloatArray
    """Unit vector along the side (the lane direction) (2,)."""
    inward: FloatArray
    """Unit vector into the region, square to the side (2,)."""
    depth_from_m: float
    depth_to_m: float
    """The strip: points this far (from … to) from the side, measured along ``inward`` [m]."""


def plan_base_parts(
    polygon_world_m: npt.ArrayLike,
    plane_normal: npt.ArrayLike,
    working_height_m: float,
    lamp_footprint_radius_m: float,
    *,
    ik: LampIk,
    obstacles: Sequence[ObstacleBox] = (),
    floor_free: Callable[[float, float], bool] | None = None,
    run_up_m: float = 0.05,
    lane_extension_m: float | None = None,
    seam_overlap_m: float = 0.03,
    base_radius_m: float = 0.30,
    clearance_m: float = 0.05,
    check_part: Callable[[BasePart], object] | None = None,
    max_parts: int = 12,
) -> list[BasePart]:
    """Split a level region into lane-friendly strips, each reachable from one base pose beside the region.

    The region's bounding rectangle gives the sides. A strip runs along one side (its lanes too, along the base's
    y axis); it is as deep as one base pose reaches (one strip, or two from opposite sides when the region is
    deeper), and is cut along its length into the fewest parts whose lanes — grown by ``lane_extension_m`` at
    both ends for the footprint overshoot and the run-up — fit in the reach map at the strip's depth.
    Neighbouring parts overlap by ``seam_overlap_m``. Each part's base stands on free floor, as close to the
    region as obstacles allow, centred on its part. When ``check_part`` is given, every part is verified with
    it (e.g. planning its real lamp path and solving IK with collision checks); a layout with a failing part is
    dropped for the next-best one (another stand-off, shorter parts, the other side).

    Args:
        polygon_world_m: Region corners on the surface, shape (P, 3) [m], world frame.
        plane_normal: Unit normal out of the surface (near +z: automatic placement needs a level surface).
        working_height_m: Lamp face height above the surface [m].
        lamp_footprint_radius_m: Radius of the lamp's footprint at that height [m].
        ik: The lamp IK (its kinematics).
        obstacles: Boxes (table, objects) the base must not stand on.
        floor_free: Optional floor test floor_free(x, y) -> bool (e.g. from the world model).
        run_up_m: Run-up distance beyond the footprint [m] (used when lane_extension_m is None).
        lane_extension_m: How far lanes run past a part's ends (coverage overshoot + run-up) [m];
            None = footprint radius + run-up (the most the coverage planner uses).
        seam_overlap_m: Neighbouring parts overlap by this much [m].
        base_radius_m: The base's footprint radius [m].
        clearance_m: Extra clearance of the base from obstacles [m].
        check_part: Optional verifier: returns anything (kept as ``BasePart.verified``) or raises
            UnreachableError when the part's real path cannot be done from its base.
        max_parts: Give up on layouts with more parts than this.

    Returns:
        The parts, in visiting order (along the first side, then back along the opposite one).

    Raises:
        InputError: A surface that is not level, or a bad polygon.
        UnreachableError: No layout reaches the whole region from free floor (the message says what fails).
    """
    P = np.asarray(polygon_world_m, dtype=np.float64)
    n = np.asarray(plane_normal, dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 3:
        raise InputError(f"polygon_world_m must have shape (P ≥ 3, 3); got {P.shape}")
    if n[2] < 0.97:
        raise InputError(
            f"automatic base placement needs a level surface (normal within 14° of +z); got {n}: place the base by hand"
        )
    region = Polygon(P[:, :2])
    if not region.is_valid or region.area <= 0:
        raise InputError("the region polygon is not a simple polygon with area")
    z_surface = float(P[:, 2].mean())
    z_lamp = round(z_surface + working_height_m * n[2], 3)
    reach = reach_map(ik, z_lamp)
    ext = lamp_footprint_radius_m + run_up_m if lane_extension_m is None else float(lane_extension_m)
    if ext < 0 or seam_overlap_m < 0:
        raise InputError(f"lane extension ({ext} m) and seam overlap ({seam_overlap_m} m) must be ≥ 0")
    if not np.any(reach.half_width_m > ext + seam_overlap_m):
        raise UnreachableError(
            f"the lamp cannot reach {working_height_m} m above the surface at z = {z_surface:.2f}"
            f" m with room for the lane extension ({ext:.2f} m each end) from any base pose"
        )
    blocked = [box(*(b.center_m[:2] - b.size_m[:2] / 2), *(b.center_m[:2] + b.size_m[:2] / 2)) for b in obstacles]
    ctx = _Context(
        region=region,
        reach=reach,
        ext=ext,
        seam=seam_overlap_m,
        radius=base_radius_m,
        clearance=clearance_m,
        blocked=blocked,
        floor_free=floor_free,
        z_surface=z_surface,
        normal=n,
        z0=P[0],
    )
    return _first_feasible_layout(ctx, _row_layouts(region, seam_overlap_m), check_part, max_parts)


def _row_layouts(region: Polygon, seam_overlap_m: float) -> list[list[_Row]]:
    """Candidate layouts, long sides first: one strip from either side, or two from opposite sides."""
    rect = shapely.get_coordinates(region.minimum_rotated_rectangle)[:4]
    edges = [(rect[e], rect[(e + 1) % 4]) for e in range(4)]
    lengths = [float(np.linalg.norm(b - a)) for a, b in edges]
    centre = rect.mean(axis=0)
    sides = []
    for a, b in edges:
        t = (b - a) / np.linalg.norm(b - a)
        m = np.array([-t[1], t[0]])
        if (centre - a) @ m < 0:
            m = -m
        sides.append((a, t, m))
    long_first = sorted(range(2), key=lambda e: -lengths[e])  # edge pairs (0, 2) and (1, 3)

    def row(s: int, depth_to_m: float) -> _Row:
        corner, tangent, inward = sides[s]
        return _Row(side=s, corner_m=corner, tangent=tangent, inward=inward, depth_from_m=0.0, depth_to_m=depth_to_m)

    layouts: list[list[_Row]] = []
    for e in long_first:
        depth = lengths[(e + 1) % 4]
        layouts += [[row(s, depth)] for s in (e, e + 2)]
        half = 0.5 * (depth + seam_overlap_m)
        layouts.append([row(s, min(half, depth)) for s in (e, e + 2)])
    return layouts


def _first_feasible_layout(
    ctx: _Context, layouts: list[list[_Row]], check_part: Callable[[BasePart], object] | None, max_parts: int
) -> list[BasePart]:
    """The parts of the layout with the fewest parts (then the earliest) whose parts all pass check_part."""
    reasons: list[str] = []
    options = []  # (parts count, layout index, per-row candidate lists)
    for li, rows in enumerate(layouts):
        per_row = [ctx.row_candidates(r) for r in rows]
        if all(per_row):
            options.append((sum(c[0][0] for c in per_row), li, per_row))
        else:
            reasons.append(ctx.why_not(rows))
    if not options:
        if all("free floor" in r for r in reasons):
            raise UnreachableError("no free floor for the base beside the region (every candidate pose collides)")
        raise UnreachableError("no base layout reaches the whole region: " + "; ".join(dict.fromkeys(reasons)))
    options.sort(key=lambda o: (o[0], o[1]))
    failures: list[str] = []
    for count, _li, per_row in options:
        if count > max_parts:
            break
        parts: list[BasePart] | None = []
        for cands in per_row:
            row_parts = _first_verified(cands, check_part, failures)
            if row_parts is None:
                parts = None
                break
            parts += row_parts
        if parts is not None:
            return parts
    raise UnreachableError(
        "no base layout with at most {} parts gets a fully reachable lamp path: {}".format(
            max_parts, "; ".join(dict.fromkeys(failures[:4])) or "every layout needs more parts"
        )
    )


def _first_verified(cands, check_part, failures: list[str]) -> list[BasePart] | None:
    """The first candidate row (fewest parts first) whose parts all pass check_part; None if none does."""
    for _count, _standoff, parts in cands:
        if check_part is None:
            return parts
        done = []
        for p in parts:
            try:
                done.append(dataclasses.replace(p, verified=check_part(p)))
            except UnreachableError as exc:
                c = p.polygon_world_m.mean(axis=0)
                failures.append(
                    f"the part around x = {c[0]:.2f}, y = {c[1]:.2f} m from the base at"
                    f" ({p.T_world_base[0, 3]:.2f}, {p.T_world_base[1, 3]:.2f}) m: {exc}"
                )
                break
        else:
            return done
    return None


@dataclasses.dataclass(kw_only=True)
class _Context:
    region: Polygon
    reach: ReachMap
    ext: float
    seam: float
    radius: float
    clearance: float
    blocked: list[Polygon]
    floor_free: Callable[[float, float], bool] | None
    z_surface: float
    normal: FloatArray
    z0: FloatArray

    def strip(self, row: _Row) -> BaseGeometry:
        a, t, m = row.corner_m, row.tangent, row.inward
        big = 10.0
        pts = [
            a - t * big + m * row.depth_from_m,
            a + t * big + m * row.depth_from_m,
            a + t * big + m * row.depth_to_m,
            a - t * big + m * row.depth_to_m,
        ]
        return self.region.intersection(Polygon(pts))

    def free(self, xy: FloatArray) -> bool:
        foot = Point(xy).buffer(self.radius + self.clearance)
        if foot.intersects(self.region) or any(foot.intersects(b) for b in self.blocked):
            return False
        if self.floor_free is not None:
            ring = [xy + self.radius * np.array([np.cos(p), np.sin(p)]) for p in np.linspace(0, 2 * np.pi, 12)]
            return all(self.floor_free(float(x), float(y)) for x, y in [xy, *ring])
        return True

    def row_candidates(self, row: _Row) -> list[tuple[int, float, list[BasePart]]]:
        """Part layouts of a row, fewest parts first, then nearest stand-off: (count, stand-off, parts)."""
        piece = self.strip(row)
        if piece.is_empty or piece.area <= 0:
            return [(0, 0.0, [])]
        coords = np.asarray(shapely.get_coordinates(piece))
        u = (coords - row.corner_m) @ row.tangent
        d = (coords - row.corner_m) @ row.inward
        u0, u1 = float(u.min()), float(u.max())
        d0, d1 = float(d.min()), float(d.max())
        out = []
        s_min = self.radius + self.clearance
        for standoff in np.arange(s_min, s_min + 0.40 + 1e-9, 0.02):
            h = self.reach.lateral_half_width(standoff + d0, standoff + d1) - self.ext
            if h <= self.seam:
                continue
            length = u1 - u0
            k = max(1, int(np.ceil((length - self.seam) / (2 * h - self.seam) - 1e-9)))
            ell = (length + (k - 1) * self.seam) / k
            slack = 0.5 * (2 * h - ell)
            parts: list[BasePart] = []
            for j in range(k):
                ua = u0 + j * (ell - self.seam)
                ub = ua + ell
                T = None
                for shift in sorted(np.linspace(-slack, slack, 9), key=abs):
                    xy = row.corner_m + row.tangent * (0.5 * (ua + ub) + shift) - row.inward * standoff
                    if self.free(xy):
                        yaw = float(np.arctan2(row.inward[1], row.inward[0]))
                        T = planar_pose(float(xy[0]), float(xy[1]), yaw)
                        break
                if T is None:
                    parts = []
                    break
                slab = Polygon(
                    [
                        row.corner_m + row.tangent * ua - row.inward * 10,
                        row.corner_m + row.tangent * ub - row.inward * 10,
                        row.corner_m + row.tangent * ub + row.inward * 10,
                        row.corner_m + row.tangent * ua + row.inward * 10,
                    ]
                )
                sub = piece.intersection(slab)
                for poly in getattr(sub, "geoms", [sub]):
                    if poly.geom_type != "Polygon" or poly.area < 1e-4:
                        continue
                    clean = shapely.set_precision(poly, 1e-6).simplify(1e-6)
                    xy_p = np.asarray(clean.exterior.coords)[:-1]
                    z = self.z0[2] - ((xy_p - self.z0[:2]) @ self.normal[:2]) / self.normal[2]
                    parts.append(
                        BasePart(
                            T_world_base=T,
                            polygon_world_m=np.column_stack([xy_p, z]),
                            lane_direction_world=T[:3, 1].copy(),
                            area_m2=float(clean.area),
                        )
                    )
            if parts:
                out.append((k, float(standoff), parts))
        out.sort(key=lambda c: (c[0], c[1]))
        return out

    def why_not(self, rows: list[_Row]) -> str:
        for row in rows:
            piece = self.strip(row)
            if piece.is_empty:
                continue
            d = (np.asarray(shapely.get_coordinates(piece)) - row.corner_m) @ row.inward
            s_min = self.radius + self.clearance
            if self.reach.lateral_half_width(s_min + d.min(), s_min + d.max()) - self.ext <= self.seam:
                return (
                    f"a strip {d.max() - d.min():.2f} m deep is out of reach from a base {s_min:.2f} m from its side"
                    " (the lamp reaches only about 0.35–0.75 m ahead of the base, less with the lane run-up)"
                )
        return "no free floor for the base beside the region"
