"""The region to disinfect: corners → least-squares plane → simple polygon in the plane's 2D frame."""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon

from app.exceptions import RegionError

FloatArray = npt.NDArray[np.float64]

MIN_CORNER_SEPARATION_M = 0.005
"""Corners closer than this are duplicates [m]."""
MAX_CORNER_COORDINATE_M = 1000.0
"""A corner farther than this from the robot is a typo (and would overflow the plane fit) [m]."""
MIN_REGION_WIDTH_M = 0.01
"""A region narrower than this (corners on a line) is rejected [m]."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plane:
    """A plane fitted to points, with a frame: origin on the plane, z = unit normal (upwards)."""

    T_world_plane: FloatArray
    """Plane frame in the world frame, 4x4; its x axis is the region's longest direction."""
    rms_m: float
    """RMS distance of the fitted points from the plane [m]."""

    @property
    def origin_m(self) -> FloatArray:
        """A point on the plane [m], shape (3,)."""
        return self.T_world_plane[:3, 3]

    @property
    def normal(self) -> FloatArray:
        """Unit normal pointing out of the surface (towards the lamp side), shape (3,)."""
        return self.T_world_plane[:3, 2]

    def to_plane(self, points_m: npt.ArrayLike) -> FloatArray:
        """World points → plane coordinates (u, v, height above the plane), shape (N, 3)."""
        R, o = self.T_world_plane[:3, :3], self.T_world_plane[:3, 3]
        return (np.asarray(points_m, dtype=np.float64).reshape(-1, 3) - o) @ R

    def to_world(self, uvw: npt.ArrayLike) -> FloatArray:
        """Plane coordinates (u, v[, w]) → world points, shape (N, 3)."""
        q = np.asarray(uvw, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        if q.shape[1] == 2:
            q = np.hstack([q, np.zeros((q.shape[0], 1))])
        return q @ self.T_world_plane[:3, :3].T + self.T_world_plane[:3, 3]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Region:
    """A simple polygon (convex or not) on a fitted plane."""

    plane: Plane
    polygon_uv_m: FloatArray
    """Polygon vertices in the plane frame (u, v), counter-clockwise seen from the normal, shape (P, 2) [m]."""
    corners_world_m: FloatArray
    """The corners as given, shape (P, 3) [m]."""

    @cached_property
    def shape(self) -> Polygon:
        """The polygon as a shapely geometry in plane coordinates (built once: a plan asks for it ~50 times)."""
        return Polygon(self.polygon_uv_m)

    @property
    def area_m2(self) -> float:
        """Polygon area [m²]."""
        return float(self.shape.area)

    @property
    def polygon_world_m(self) -> FloatArray:
        """The polygon's vertices projected onto the plane, world frame, shape (P, 3)."""
        return self.plane.to_world(self.polygon_uv_m)

    def contains_uv(self, uv_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether plane points (u, v) lie inside the polygon (boundary included), shape (N,)."""
        uv = np.asarray(uv_m, dtype=np.float64).reshape(-1, 2)
        # intersects_xy tests coordinates without building a point geometry each (≈ 15x faster than covers on
        # shapely.points); for a point and a polygon "intersects" is "covers": the boundary counts as inside.
        return np.asarray(shapely.intersects_xy(self.shape, uv[:, 0], uv[:, 1]), dtype=bool)


def _parse_corners(corners_m: npt.ArrayLike) -> FloatArray:
    c = np.asarray(corners_m, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise RegionError(f"corners must be a list of (x, y, z) points; got an array of shape {c.shape}")
    if c.shape[0] < 3:
        raise RegionError(f"{c.shape[0]} corner(s) given: a region needs at least 3 corners")
    if not np.all(np.isfinite(c)):
        raise RegionError("a corner coordinate is not a finite number")
    if np.abs(c).max() > MAX_CORNER_COORDINATE_M:
        i = int(np.argmax(np.abs(c).max(axis=1)))
        raise RegionError(
            f"corner {i + 1} {c[i].tolist()} is not allowed: coordinates must lie within ±{MAX_CORNER_COORDINATE_M:g} m"
        )
    for i in range(c.shape[0]):
        j = (i + 1) % c.shape[0]
        gap = np.linalg.norm(c[i] - c[j])
        if gap < MIN_CORNER_SEPARATION_M:
            raise RegionError(
                f"corners {i + 1} and {j + 1} coincide ({np.round(c[i], 4).tolist()}, {gap * 1000:.1f} mm apart);"
                f" corners must be at least {MIN_CORNER_SEPARATION_M * 1000:.0f} mm apart"
            )
    return c


def fit_plane(points_m: npt.ArrayLike, *, up: npt.ArrayLike = (0.0, 0.0, 1.0)) -> Plane:
    """Least-squares plane through points (SVD of the centred points).

    The normal is oriented to have a positive component along ``up``; the frame's x axis is the
    points' principal direction within the plane.

    Raises:
        RegionError: fewer than 3 points, or points that are (nearly) collinear.
    """
    c = _parse_corners(points_m)
    centroid = c.mean(axis=0)
    _, s, vt = np.linalg.svd(c - centroid)
    if s[1] / np.sqrt(c.shape[0]) < MIN_REGION_WIDTH_M / 4:
        raise RegionError(
            f"the corners are (nearly) collinear: they span only {2 * s[1] / np.sqrt(c.shape[0]) * 1000:.1f} mm across;"
            f" a region must be at least {MIN_REGION_WIDTH_M * 1000:.0f} mm wide"
        )
    normal = vt[2]
    if normal @ np.asarray(up, dtype=np.float64) < 0:
        normal = -normal
    x_axis = vt[0] - (vt[0] @ normal) * normal
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x_axis, y_axis, normal, centroid
    rms = float(np.sqrt(np.mean(((c - centroid) @ normal) ** 2)))
    return Plane(T_world_plane=T, rms_m=rms)


def make_region(
    corners_m: npt.ArrayLike, *, up: npt.ArrayLike = (0.0, 0.0, 1.0), lane_direction: npt.ArrayLike | None = None
) -> Region:
    """Corners (world frame, in order around the boundary) → fitted plane → validated polygon.

    The plane frame's x axis (the lane direction) is the polygon's longest direction (its minimum-area
    bounding rectangle's long side), so lanes are as long as possible — or ``lane_direction`` projected
    onto the plane when given (e.g. along the robot's reach).

    Raises:
        RegionError: too few, duplicate or collinear corners, or a self-intersecting outline.
    """
    corners = _parse_corners(corners_m)
    plane = fit_plane(corners, up=up)
    uv = plane.to_plane(corners)[:, :2]
    poly = Polygon(uv)
    if not poly.is_valid:
        raise RegionError(
            f"the corners' outline crosses itself ({shapely.is_valid_reason(poly)}); give the corners in order around"
            " the boundary"
        )
    if poly.area < MIN_REGION_WIDTH_M**2:
        raise RegionError(f"the region's area is {poly.area * 1e4:.2f} cm²: corners too close or collinear")
    if lane_direction is None:
        rect = np.asarray(poly.minimum_rotated_rectangle.exterior.coords)[:4]  # pyright: ignore[reportAttributeAccessIssue]
        edges = np.diff(np.vstack([rect, rect[:1]]), axis=0)
        longest = edges[np.argmax(np.linalg.norm(edges, axis=1))]
    else:
        d = np.asarray(lane_direction, dtype=np.float64).reshape(3) @ plane.T_world_plane[:3, :3]
        if np.hypot(d[0], d[1]) < 1e-6:
            raise RegionError(
                f"lane direction {np.asarray(lane_direction).tolist()} is perpendicular to the region's plane"
            )
        longest = d[:2]
    angle = float(np.arctan2(longest[1], longest[0]))
    c, s = np.cos(angle), np.sin(angle)
    T = plane.T_world_plane.copy()
    x_new = c * T[:3, 0] + s * T[:3, 1]
    y_new = -s * T[:3, 0] + c * T[:3, 1]
    T[:3, 0], T[:3, 1] = x_new, y_new
    plane = Plane(T_world_plane=T, rms_m=plane.rms_m)
    uv = plane.to_plane(corners)[:, :2]
    if Polygon(uv).exterior.is_ccw is False:
        uv = uv[::-1]
    return Region(plane=plane, polygon_uv_m=uv, corners_world_m=corners)
