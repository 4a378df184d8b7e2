"""Base placement: split a table-top region into parts, each reachable from one base pose on free floor."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import shapely
from shapely.affinity import affine_transform
from shapely.geometry import Point, Polygon, box

from app.exceptions import InputError, UnreachableError
from app.robot.ik import IkParams, LampIk
from app.robot.timing import planar_pose

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObstacleBox:
    """An axis-aligned box in the world frame (table, object): no base on it, no arm link through it."""

    center_m: FloatArray
    """Centre, shape (3,) [m]."""
    size_m: FloatArray
    """Edge lengths (x, y, z), shape (3,) [m]."""

    def __post_init__(self) -> None:
        c, s = np.asarray(self.center_m, float).reshape(3), np.asarray(self.size_m, float).reshape(3)
        if np.any(~(s > 0)):
            raise InputError(f"box size must be > 0 m; got {s}")
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "size_m", s)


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
    """Where the lamp reaches, pointing straight down at one height, on a grid in the base frame (cached)."""

    def __init__(self, ik: LampIk, lamp_z_m: float, *, step_m: float = 0.04) -> None:
        """Sweep IK over x ∈ [0, 1], y ∈ [0, 0.9] (mirrored for y < 0: the Fetch arm is symmetric)."""
        quick = LampIk(ik.kin, params=dataclasses.replace(ik.params, n_random_seeds=3, cold_iterations=80))
        self.step_m = step_m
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

    def eroded(self, along_y_m: float, along_x_m: float) -> Polygon:
        """The reachable set shrunk by a lane overshoot along y and a margin along x, as a base-frame polygon."""
        ny = int(np.ceil(along_y_m / self.step_m))
        nx = int(np.ceil(along_x_m / self.step_m))
        ok = self.ok.copy()
        for k in range(1, ny + 1):
            ok[:, k:] &= self.ok[:, :-k]
            ok[:, :-k] &= self.ok[:, k:]
        base = ok.copy()
        for k in range(1, nx + 1):
            ok[k:] &= base[:-k]
            ok[:-k] &= base[k:]
        h = self.step_m / 2
        cells = [box(x - h, y - h, x + h, y + h) for i, x in enumerate(self.xs) for j, y in enumerate(self.ys) if ok[i, j]]
        if not cells:
            return Polygon()
        merged = shapely.union_all(cells).buffer(-0.25 * self.step_m).buffer(0.25 * self.step_m)
        return merged.simplify(0.25 * self.step_m)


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
    seam_overlap_m: float = 0.03,
    base_radius_m: float = 0.30,
    clearance_m: float = 0.05,
    sample_step_m: float = 0.03,
) -> list[BasePart]:
    """Split a region into parts, each reachable from one base pose, lamp pointing along −normal.

    Lanes of a part run along its base's y axis and overshoot the part by the footprint plus the run-up, so the
    reach is checked for the part grown by that much along y (and by the seam overlap along x).

    Args:
        polygon_world_m: Region corners on the surface, shape (P, 3) [m], world frame.
        plane_normal: Unit normal out of the surface (near +z: automatic placement needs a level surface).
        working_height_m: Lamp face height above the surface [m].
        lamp_footprint_radius_m: Radius of the lamp's footprint at that height [m].
        ik: The lamp IK (its kinematics).
        obstacles: Boxes (table, objects) the base must not stand on.
        floor_free: Optional floor test floor_free(x, y) -> bool (e.g. from the voxel map).
        run_up_m: Run-up distance beyond the footprint [m].
        seam_overlap_m: Neighbouring parts overlap by this much [m].
        base_radius_m: The base's footprint radius [m].
        clearance_m: Extra clearance of the base from obstacles [m].
        sample_step_m: Spacing of the region samples that must be covered [m].

    Returns:
        The parts, in the order to visit them.

    Raises:
        InputError: A surface that is not level, or a bad polygon.
        UnreachableError: Some of the region is reachable from no free base pose (the message says how much).
    """
    P = np.asarray(polygon_world_m, dtype=np.float64)
    n = np.asarray(plane_normal, dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 3:
        raise InputError(f"polygon_world_m must have shape (P ≥ 3, 3); got {P.shape}")
    if n[2] < 0.97:
        raise InputError(f"automatic base placement needs a level surface (normal within 14° of +z); got {n}:"
                         " place the base by hand")
    region = Polygon(P[:, :2])
    if not region.is_valid or region.area <= 0:
        raise InputError("the region polygon is not a simple polygon with area")
    z_lamp = float(P[:, 2].mean() + working_height_m * n[2])
    reach = ReachMap(ik, z_lamp)
    overshoot = lamp_footprint_radius_m + run_up_m
    reach_poly = reach.eroded(overshoot, seam_overlap_m)
    if reach_poly.is_empty:
        raise UnreachableError(f"the lamp cannot reach {working_height_m} m above the surface at z = {P[:, 2].mean():.2f}"
                               " m with room for the lane overshoot from any base pose")
    samples = _grid_in(region, sample_step_m)
    candidates = _candidate_poses(region, base_radius_m, clearance_m, obstacles, floor_free)
    if not candidates:
        raise UnreachableError("no free floor for the base beside the region (every candidate pose collides)")
    reach_world = [_transform_polygon(reach_poly, T) for T in candidates]
    covered = np.array([shapely.contains_xy(rw, samples[:, 0], samples[:, 1]) for rw in reach_world])
    todo = np.ones(samples.shape[0], dtype=bool)
    chosen: list[int] = []
    while todo.any():
        gain = (covered & todo).sum(axis=1)
        best = int(np.argmax(gain))
        if gain[best] == 0:
            frac = todo.mean()
            c = samples[todo].mean(axis=0)
            raise UnreachableError(
                f"{100 * frac:.0f} % of the region (around x = {c[0]:.2f}, y = {c[1]:.2f} m) is out of reach from"
                f" every free base pose: the lamp reaches only about 0.35–0.75 m ahead of the base"
            )
        chosen.append(best)
        todo &= ~covered[best]
    parts: list[BasePart] = []
    done = Polygon()
    chosen.sort(key=lambda k: (round(float(np.arctan2(candidates[k][1, 0], candidates[k][0, 0])), 2), candidates[k][0, 3]))
    for k in chosen:
        piece = region.intersection(reach_world[k])
        if not done.is_empty:
            piece = piece.difference(done.buffer(-seam_overlap_m))
        done = done.union(piece)
        for poly in getattr(piece, "geoms", [piece]):
            if poly.geom_type != "Polygon" or poly.area < 4 * seam_overlap_m**2:  # drop seam slivers
                continue
            xy = np.asarray(poly.exterior.coords)[:-1]
            z = P[:, 2].mean() - ((xy - P[0, :2]) @ n[:2]) / n[2]  # on the plane through P[0]
            T = candidates[k]
            parts.append(BasePart(T_world_base=T, polygon_world_m=np.column_stack([xy, z]),
                                  lane_direction_world=T[:3, 1].copy(), area_m2=float(poly.area)))
    return parts


def _grid_in(region: Polygon, step: float) -> FloatArray:
    x0, y0, x1, y1 = region.bounds
    xs, ys = np.meshgrid(np.arange(x0 + step / 2, x1, step), np.arange(y0 + step / 2, y1, step))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    return pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]


def _transform_polygon(poly: Polygon, T: FloatArray) -> Polygon:
    c, s, tx, ty = T[0, 0], T[1, 0], T[0, 3], T[1, 3]
    return affine_transform(poly, [c, -s, s, c, tx, ty])


def _candidate_poses(region: Polygon, radius: float, clearance: float, obstacles, floor_free) -> list[FloatArray]:
    """Base poses facing the region from each side of its oriented bounding box, on free floor."""
    rect = region.minimum_rotated_rectangle
    corners = np.asarray(rect.exterior.coords)[:4]
    centre = corners.mean(axis=0)
    out = []
    blocked = [box(*(b.center_m[:2] - b.size_m[:2] / 2), *(b.center_m[:2] + b.size_m[:2] / 2)) for b in obstacles]
    for e in range(4):
        a, b = corners[e], corners[(e + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([t[1], -t[0]])
        if (centre - a) @ nrm > 0:
            nrm = -nrm  # outward
        yaw = float(np.arctan2(-nrm[1], -nrm[0]))  # face the region
        length = float(np.linalg.norm(b - a))
        for standoff in np.arange(radius + clearance, radius + clearance + 0.31, 0.05):
            for u in np.arange(-0.2, length + 0.2 + 1e-9, 0.1):
                xy = a + t * u + nrm * standoff
                foot = Point(xy).buffer(radius + clearance)
                if foot.intersects(region) or any(foot.intersects(bb) for bb in blocked):
                    continue
                if floor_free is not None:
                    ring = [xy + radius * np.array([np.cos(p), np.sin(p)]) for p in np.linspace(0, 2 * np.pi, 12)]
                    if not all(floor_free(float(x), float(y)) for x, y in [xy, *ring]):
                        continue
                out.append(planar_pose(float(xy[0]), float(xy[1]), yaw))
    return out
