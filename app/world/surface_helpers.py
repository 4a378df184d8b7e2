"""Surface helpers: snap a click to the supporting surface's corners, and find the table automatically."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import open3d as o3d
from scipy import ndimage
from scipy.spatial import ConvexHull
from shapely.geometry import MultiPoint, Polygon

from app.exceptions import CloudError, InputError
from app.world.cloud import Cloud

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SurfacePatch:
    """A planar surface found in a cloud and four proposed region corners on it."""

    corners_m: FloatArray
    """The patch's minimum-area rectangle inset by the margin, on the plane, counter-clockwise seen from
    the normal's side, shape (4, 3) [m]."""
    origin_m: FloatArray
    """A point of the plane (the inliers' centroid), shape (3,) [m]."""
    normal: FloatArray
    """Unit plane normal, oriented along ``up``, shape (3,)."""
    rms_m: float
    """RMS distance of the patch's inliers from the plane [m]."""
    inlier_count: int
    """Cloud points in the connected patch."""
    area_m2: float
    """Area of the patch (holes left by objects filled) [m²]."""
    fill_fraction: float
    """Fraction of the (un-inset) rectangle the patch covers: near 1 for a rectangular table."""


def _points(cloud: Cloud | npt.ArrayLike) -> FloatArray:
    p = cloud.points_m if isinstance(cloud, Cloud) else np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if p.shape[0] < 3:
        raise CloudError(f"the cloud has {p.shape[0]} finite point(s): nothing to find a surface in")
    return p


def ransac_plane(
    points_m: FloatArray, *, distance_threshold_m: float = 0.01, iterations: int = 500, seed: int = 0
) -> tuple[FloatArray, float]:
    """RANSAC plane (numpy, seeded), then a least-squares refit on its inliers.

    Open3D's ``segment_plane`` runs its trials on several threads and gives a different plane from
    call to call even with ``o3d.utility.random.seed`` set (auto-corners moved by µm between calls);
    this one draws its trials from ``np.random.default_rng(seed)``, so the same points give the same
    plane bit for bit.

    Returns:
        (unit normal n (3,), offset d) with n·p + d = 0 on the plane; n's sign is arbitrary.

    Raises:
        CloudError: Fewer than 3 points.
    """
    if points_m.shape[0] < 3:
        raise CloudError(f"a plane needs ≥ 3 points; got {points_m.shape[0]}")
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    rng = np.random.default_rng(seed)
    best_count, best_model = -1, None
    chunk = max(1, min(int(iterations), 2_000_000 // max(len(pts), 1)))
    for start in range(0, int(iterations), chunk):
        m = min(chunk, int(iterations) - start)
        tri = pts[rng.integers(0, len(pts), size=(m, 3))]  # (m, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-12
        if not np.any(ok):
            continue
        n, p0 = n[ok] / norm[ok, None], tri[ok, 0]
        d = -np.einsum("ij,ij->i", n, p0)
        counts = np.count_nonzero(np.abs(pts @ n.T + d) < distance_threshold_m, axis=0)
        i = int(np.argmax(counts))  # the first best: ties resolve the same way every time
        if counts[i] > best_count:
            best_count, best_model = int(counts[i]), (n[i], float(d[i]))
    if best_model is None:
        raise CloudError(f"the {pts.shape[0]} points are all collinear: no plane fits them")
    model_n, model_d = best_model
    q = pts[np.abs(pts @ model_n + model_d) < distance_threshold_m]
    c = q.mean(axis=0)
    n = np.linalg.svd(q - c, full_matrices=False)[2][2]
    if n @ model_n < 0:
        n = -n
    return n, float(-n @ c)


def _plane_axes(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, a)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)


def _patch(
    points_m: FloatArray,
    normal: FloatArray,
    offset: float,
    *,
    seed_m: FloatArray | None,
    distance_threshold_m: float,
    cell_m: float,
    margin_m: float,
    trim: float = 0.001,
) -> SurfacePatch:
    """The connected inlier patch (holes filled) that holds ``seed_m`` (or the largest), and its corners."""
    dist = points_m @ normal + offset
    inl = points_m[np.abs(dist) < distance_threshold_m]
    u, v = _plane_axes(normal)
    uv = np.c_[inl @ u, inl @ v]
    lo = uv.min(axis=0) - 2 * cell_m
    ij = np.floor((uv - lo) / cell_m).astype(np.int64)
    img = np.zeros(ij.max(axis=0) + 3, dtype=bool)
    img[ij[:, 0], ij[:, 1]] = True
    img = ndimage.binary_fill_holes(ndimage.binary_closing(img, iterations=2))
    labels, count = ndimage.label(img, structure=np.ones((3, 3)))  # type: ignore[misc]
    if count == 0:
        raise CloudError("the plane has no connected patch of points")
    if seed_m is None:
        keep = int(np.argmax(np.bincount(labels.ravel())[1:])) + 1
    else:
        s = np.floor((np.array([seed_m @ u, seed_m @ v]) - lo) / cell_m).astype(np.int64)
        occ = np.argwhere(labels > 0)
        nearest = occ[np.argmin(np.sum((occ - s) ** 2, axis=1))]
        keep = labels[nearest[0], nearest[1]]
    area = float(np.count_nonzero(labels == keep)) * cell_m * cell_m
    in_patch = labels[ij[:, 0], ij[:, 1]] == keep
    q, q_uv = inl[in_patch], uv[in_patch]
    if q.shape[0] < 3:
        raise CloudError(f"the surface patch holds only {q.shape[0]} point(s)")
    # Refit the plane to the patch, then the rectangle: its orientation from the hull, its extent from
    # trimmed quantiles along its axes (the hull alone grabs the sensor's 3σ outliers at the edges).
    origin = q.mean(axis=0)
    n_fit = np.linalg.svd(q - origin, full_matrices=False)[2][2]
    normal = n_fit if n_fit @ normal >= 0 else -n_fit
    offset = float(-normal @ origin)
    u, v = _plane_axes(normal)
    q_uv = np.c_[q @ u, q @ v]
    box = MultiPoint(q_uv[ConvexHull(q_uv).vertices]).minimum_rotated_rectangle
    if not isinstance(box, Polygon):
        raise CloudError(f"the surface patch's {q.shape[0]} points lie on a line: no rectangle fits them")
    hull = np.asarray(box.exterior.coords)
    edge = hull[1] - hull[0]
    ax1 = edge / np.linalg.norm(edge)
    ax2 = np.array([-ax1[1], ax1[0]])
    s1, s2 = q_uv @ ax1, q_uv @ ax2
    lo1, hi1 = np.quantile(s1, [trim, 1 - trim])
    lo2, hi2 = np.quantile(s2, [trim, 1 - trim])
    rect = Polygon([a * ax1 + b * ax2 for a, b in ((lo1, lo2), (hi1, lo2), (hi1, hi2), (lo1, hi2))])
    inset = rect.buffer(-margin_m, join_style="mitre")
    if not isinstance(inset, Polygon) or inset.is_empty or len(inset.exterior.coords) != 5:
        raise CloudError(
            f"the surface patch ({area:.3f} m²) is too small for a {margin_m * 100:.1f} cm inset on every side"
        )
    ring = np.asarray(inset.exterior.coords)[:4]
    if Polygon(ring).exterior.is_ccw is False:
        ring = ring[::-1]
    return SurfacePatch(
        corners_m=ring[:, :1] * u + ring[:, 1:] * v - offset * normal,  # n·p + d = 0
        origin_m=origin,
        normal=normal,
        rms_m=float(np.sqrt(np.mean((q @ normal + offset) ** 2))),
        inlier_count=int(q.shape[0]),
        area_m2=float(area),
        fill_fraction=float(min(area / rect.area, 1.0)),
    )


def snap_to_surface(
    cloud: Cloud | npt.ArrayLike,
    click_m: npt.ArrayLike,
    *,
    margin_m: float = 0.02,
    search_radius_m: float = 0.15,
    distance_threshold_m: float = 0.01,
    cell_m: float = 0.01,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
    seed: int = 0,
) -> SurfacePatch:
    """Click a point → RANSAC plane of the surface around it → 4 corners of its connected patch, inset.

    The plane is fitted to the cloud points within ``search_radius_m`` of the click; then every cloud
    point within ``distance_threshold_m`` of it is an inlier, the inliers are rasterised at ``cell_m``
    in the plane (gaps closed, holes left by objects filled) and the connected piece under the click
    gives the corners: its minimum-area rectangle shrunk by ``margin_m`` on every side.

    Args:
        cloud: World-frame cloud or points (N, 3) [m].
        click_m: The clicked point, shape (3,) [m].
        margin_m: Inset of the corners from the patch's boundary [m].
        search_radius_m: Neighbourhood of the click used to fit the plane [m].
        distance_threshold_m: Inlier distance from the plane [m].
        cell_m: Raster cell of the connectivity test [m].
        up: Orientation of the returned normal (its component along ``up`` is ≥ 0).
        seed: RANSAC seed.

    Raises:
        CloudError: Too few points near the click, or the patch is smaller than the inset.
    """
    p = _points(cloud)
    c = np.asarray(click_m, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(c)):
        raise InputError(f"the clicked point {c.tolist()} is not finite")
    dist = np.linalg.norm(p - c, axis=1)
    # The smallest neighbourhood with enough points: a click on a small box top fits the box, not the table.
    radius = next((r for r in (0.02, 0.04, 0.08) if np.count_nonzero(dist < r) >= 100), search_radius_m)
    near = p[dist < min(radius, search_radius_m)]
    if near.shape[0] < 30:
        raise CloudError(
            f"only {near.shape[0]} cloud points lie within {search_radius_m} m of the click at"
            f" {np.round(c, 3).tolist()}: click on the surface itself"
        )
    n, d = ransac_plane(near, distance_threshold_m=distance_threshold_m, seed=seed)
    if n @ np.asarray(up, dtype=np.float64) < 0:
        n, d = -n, -d
    kw = {"seed_m": c, "distance_threshold_m": distance_threshold_m, "cell_m": cell_m, "margin_m": margin_m}
    first = _patch(p, n, d, **kw)  # type: ignore[arg-type]
    return _patch(p, first.normal, -float(first.normal @ first.origin_m), **kw)  # type: ignore[arg-type]


def find_horizontal_surface(
    cloud: Cloud | npt.ArrayLike,
    robot_xy: tuple[float, float] = (0.0, 0.0),
    *,
    robot_yaw_rad: float = 0.0,
    margin_m: float = 0.02,
    min_height_m: float = 0.2,
    max_height_m: float = 1.5,
    max_distance_m: float = 2.5,
    max_tilt_rad: float = float(np.deg2rad(10.0)),
    distance_threshold_m: float = 0.01,
    cell_m: float = 0.01,
    max_planes: int = 6,
    seed: int = 0,
) -> SurfacePatch:
    """The largest roughly horizontal surface in front of the robot (world frame, +z up).

    Points between ``min_height_m`` and ``max_height_m`` (the floor excluded), ahead of the robot and
    within ``max_distance_m`` of it, are voxel-filtered to ``cell_m``; planes are peeled off by RANSAC
    (up to ``max_planes``), those tilted more than ``max_tilt_rad`` from horizontal are skipped, and the
    largest connected patch wins.

    Raises:
        CloudError: No roughly horizontal surface in the search volume.
    """
    p = _points(cloud)
    heading = np.array([np.cos(robot_yaw_rad), np.sin(robot_yaw_rad)])
    rel = p[:, :2] - np.asarray(robot_xy, dtype=np.float64)
    sel = (p[:, 2] > min_height_m) & (p[:, 2] < max_height_m) & (rel @ heading > 0)
    sel &= np.linalg.norm(rel, axis=1) < max_distance_m
    region = p[sel]
    where = (
        f"between z = {min_height_m} and {max_height_m} m, ahead of the robot at {tuple(robot_xy)} and"
        f" within {max_distance_m} m"
    )
    if region.shape[0] < 100:
        raise CloudError(f"no surface found: only {region.shape[0]} cloud points lie {where}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(region)).voxel_down_sample(cell_m)
    rest = np.asarray(pc.points)
    best: SurfacePatch | None = None
    best_plane = (np.array([0.0, 0.0, 1.0]), 0.0)
    for i in range(max_planes):
        if rest.shape[0] < 100:
            break
        n, d = ransac_plane(rest, distance_threshold_m=distance_threshold_m, seed=seed + i)
        if n[2] < 0:
            n, d = -n, -d
        on = np.abs(rest @ n + d) < distance_threshold_m
        if np.arccos(min(abs(n[2]), 1.0)) <= max_tilt_rad:
            patch = _patch(
                region, n, d, seed_m=None, distance_threshold_m=distance_threshold_m, cell_m=cell_m, margin_m=0.0
            )
            if best is None or patch.area_m2 > best.area_m2:
                best = patch
                best_plane = (n, d)
        rest = rest[~on]
    if best is None:
        raise CloudError(f"no roughly horizontal surface (tilt ≤ {np.rad2deg(max_tilt_rad):.0f}°) found {where}")
    n, d = best_plane
    return _patch(
        region, n, d, seed_m=best.origin_m, distance_threshold_m=distance_threshold_m, cell_m=cell_m, margin_m=margin_m
    )


def auto_corners(
    cloud: Cloud | npt.ArrayLike,
    robot_xy: tuple[float, float] = (0.0, 0.0),
    *,
    robot_yaw_rad: float = 0.0,
    margin_m: float = 0.02,
) -> FloatArray:
    """``--corners auto``: the corners of :func:`find_horizontal_surface`, inset by 2 cm, shape (4, 3) [m].

    Raises:
        CloudError: No roughly horizontal surface in front of the robot.
    """
    return find_horizontal_surface(cloud, robot_xy, robot_yaw_rad=robot_yaw_rad, margin_m=margin_m).corners_m
