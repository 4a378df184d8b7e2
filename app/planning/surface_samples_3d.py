"""Surface samples on the actual surface under a region: cloud points with normals and areas, for the 3D dose.

Area per sample, from the local density: after a voxel filter (edge h) a sample with k samples
within radius r (itself included) stands for πr²/k of surface — a sphere of radius r cuts a locally
flat surface in a disk of area πr². Counting neighbours rather than assuming one sample per h²
matters: sensor noise spreads a table over two or three voxel layers at h = 5 mm, which would double
its area. Biases: at a true edge (a box's rim) the disk is cut, so rim samples weigh up to ~2×; where
two faces meet (box on table) both weigh up to ~1/1.5. Unseen faces (an object's back) get no samples.
"""

from __future__ import annotations

import functools
import inspect

import numpy as np
import numpy.typing as npt
import open3d as o3d
from scipy.spatial import KDTree

from app.dose.surface import SurfaceSamples
from app.exceptions import CloudError, InputError
from app.planning.region import Region
from app.world.cloud import Cloud
from app.world.viewpoints import eyes_of, normals_facing, seen_from

FloatArray = npt.NDArray[np.float64]


def surface_samples_on_cloud(
    cloud: Cloud | npt.ArrayLike,
    region: Region,
    *,
    voxel_m: float = 0.005,
    max_below_m: float = 0.05,
    max_above_m: float = 0.4,
    normal_radius_m: float = 0.015,
    viewpoint_m: npt.ArrayLike | None = None,
) -> SurfaceSamples:
    """The cloud's surface points over the region: the supporting surface and the objects on it.

    A point is kept when its projection onto the region's plane falls inside the polygon and its
    height above the plane is within [−``max_below_m``, ``max_above_m``]: a table a little below the
    fitted plane, and the tops and sides of objects standing on it (they are dosed too).

    Args:
        cloud: World-frame cloud or points (N, 3) [m].
        region: The region (plane + polygon).
        voxel_m: Voxel filter edge h; sets the sample spacing and the area per sample [m].
        max_below_m: Deepest point kept below the plane [m].
        max_above_m: Highest point kept above the plane [m].
        normal_radius_m: Neighbourhood radius of the normal estimate (Open3D, PCA) and of the density
            that gives each sample's area [m].
        viewpoint_m: The sensor's position, shape (3,), or the camera positions of a scan from several
            poses (V, 3): normals are turned towards it (a face the sensor saw faces it; with several, the
            nearest camera that saw the point, ``app.world.viewpoints``). None turns them towards the
            plane's normal side, which leaves the sides of objects ambiguous — pass the camera position
            when there is one.

    Returns:
        Samples with unit outward normals and the area each stands for [m²].

    Raises:
        CloudError: No cloud point lies over the region.
        InputError: A non-positive size.
    """
    if not (voxel_m > 0 and normal_radius_m > 0 and max_below_m >= 0 and max_above_m >= 0):
        raise InputError(
            f"need voxel_m > 0, normal_radius_m > 0 and height limits ≥ 0; got {voxel_m}, {normal_radius_m},"
            f" {max_below_m}, {max_above_m}"
        )
    p = cloud.points_m if isinstance(cloud, Cloud) else np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    uvw = region.plane.to_plane(p)
    band = (uvw[:, 2] >= -max_below_m) & (uvw[:, 2] <= max_above_m)
    u0, v0, u1, v1 = region.shape.bounds
    pad = 2 * normal_radius_m  # neighbours just outside keep the border normals right
    box = band & (uvw[:, 0] > u0 - pad) & (uvw[:, 0] < u1 + pad) & (uvw[:, 1] > v0 - pad) & (uvw[:, 1] < v1 + pad)
    if not np.any(box):
        raise CloudError(
            f"no cloud point lies over the region ({region.area_m2:.3f} m², between {max_below_m} m below and"
            f" {max_above_m} m above its plane): is the region on the scanned surface?"
        )
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(voxel_means(p[box], float(voxel_m))))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(normal_radius_m), max_nn=30))
    pts = np.asarray(pc.points)
    nrm = np.asarray(pc.normals).copy()
    inside = region.contains_uv(region.plane.to_plane(pts)[:, :2])
    if not np.any(inside):
        raise CloudError(f"no cloud point lies over the region ({region.area_m2:.3f} m²) after filtering")
    r = float(normal_radius_m)
    counts = KDTree(pts).query_ball_point(pts[inside], r, return_length=True, workers=-1)  # counts: exact
    area = np.pi * r * r / np.maximum(np.asarray(counts, dtype=np.float64), 1.0)
    pts, nrm = pts[inside], nrm[inside]
    if viewpoint_m is None:
        flip = nrm @ region.plane.normal < 0
        nrm[flip] *= -1.0
    else:  # towards the (nearest) camera position that saw the point
        nrm = normals_facing(pts, nrm, viewpoint_m, p[in_sight_of(pts, viewpoint_m, p)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return SurfaceSamples(points_m=pts, normals=nrm, area_m2=area)


def voxel_means(points_m: FloatArray, voxel_m: float) -> FloatArray:
    """The mean of the points in each voxel of a grid fixed to the world (edges at whole multiples of voxel_m).

    Fixed to the world, not to the points' bounds (as Open3D's ``voxel_down_sample``): a region whose corners
    move keeps the very same samples where it overlaps its old self, so the shadow model's per-point tables
    made for the last plan serve the next. In the voxels' (x, y, z) index order; each mean sums its points in
    their order in the input (the same points give the same sample, bit for bit).
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.empty((0, 3))
    ijk = np.floor(p / voxel_m).astype(np.int64)
    ijk -= ijk.min(axis=0)
    span = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.column_stack([np.bincount(inverse, weights=p[:, a], minlength=counts.size) for a in range(3)])
    return sums / counts[:, None]


@functools.cache
def _bin_diagonal_rad() -> float:
    """The widest angle between two lines of sight in one bin of :func:`seen_from`'s z-buffer [rad].

    Its default bin spans ``bin_rad`` in azimuth and in elevation: two lines in it are at most √2·bin_rad apart.
    """
    return float(np.sqrt(2.0) * inspect.signature(seen_from).parameters["bin_rad"].default)


def in_sight_of(points_m: FloatArray, viewpoint_m: npt.ArrayLike, scan_points_m: FloatArray) -> npt.NDArray[np.bool_]:
    """Which scan points may stand in front of one of the points as a sensor position sees it, shape (N,).

    :func:`seen_from` asks of each point and eye whether no scan point in the point's bin of its z-buffer is
    nearer (by more than a tolerance): the answer is an "and" over those scan points, each on its own, so a
    scan point that is never in a point's bin nearer than the point changes nothing (bit for bit: rounding is
    monotonic, so the bin's minimum is the minimum of the comparisons). Such a scan point lies within the
    bin's angle of the line of sight to the point, short of it: within ``r·angle`` of the segment from the eye
    to a point at distance r, so in the box around the eye and all the points grown by that (twice the angle,
    to spare). The rest of the scan (the floor, the walls, most of a room) is dropped before the z-buffer.
    """
    p = np.asarray(scan_points_m, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    keep = np.zeros(p.shape[0], dtype=bool)
    if q.shape[0] == 0:
        return keep
    q_lo, q_hi = q.min(axis=0), q.max(axis=0)
    boxes = []
    for eye in eyes_of(viewpoint_m):
        reach_m = float(np.sqrt(np.max(np.sum((q - eye) ** 2, axis=1))))
        pad_m = 2.0 * _bin_diagonal_rad() * reach_m + 1e-6
        boxes.append((np.minimum(q_lo, eye) - pad_m, np.maximum(q_hi, eye) + pad_m))
    lo_all = np.min([lo for lo, _ in boxes], axis=0)
    hi_all = np.max([hi for _, hi in boxes], axis=0)
    z = p[:, 2]
    idx = np.flatnonzero((z >= lo_all[2]) & (z <= hi_all[2]))  # most of a room's scan is floor: out at once
    sub = p[idx]
    idx = idx[np.all((sub >= lo_all) & (sub <= hi_all), axis=1)]
    sub = p[idx]
    near = np.zeros(idx.size, dtype=bool)
    for lo, hi in boxes:
        near |= np.all((sub >= lo) & (sub <= hi), axis=1)
    keep[idx[near]] = True
    return keep
