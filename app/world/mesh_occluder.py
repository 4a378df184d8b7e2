"""The mesh occluder: shadows ray cast (Embree) against a surface reconstructed from the depth frames.

The voxel occluder inflates every object by about a voxel plus its self-clearance, so table points within
~2 cm of an object's wall come out dark although they are lit. Here the surface is a triangle mesh — a
TSDF fused from the depth frames with their known camera poses (sensor noise averages out), or, with a
cloud file only, a Poisson reconstruction of the cloud — and each shadow ray starts just off the point's
own surface along the mesh normal there, so a point's own surface never shadows it and nothing else is
ignored.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.compiled import numba
from app.exceptions import InputError
from app.world.occluder import find_keys, point_keys
from app.world.space_carving import solid_boxes
from app.world.tsdf import fused_mesh
from app.world.viewpoints import distinct_eyes
from app.world.voxel_model import column_tops_m
from app.world.voxel_raycast import point_horizons, segment_blocker, segment_hits_voxel

FloatArray = npt.NDArray[np.float64]

_GROUP = 6
"""Lamps per ball in the second horizon test of :func:`_sky_pairs` (an accumulator chunk holds ~24)."""


def depth_image_from_points(
    points_camera_m: FloatArray, K: FloatArray, shape_hw: tuple[int, int]
) -> npt.NDArray[np.float32]:
    """A depth image [m] from points in a camera's optical frame: each pixel the point nearest its centre.

    Keeps the points' lateral noise (a frame's own depth image would drop it). The noise leaves some pixels without a
    point and gives others two; of two, the one nearer the pixel's centre, whatever its depth (a sensor reports one
    depth per pixel). "The nearer depth wins" biased every face towards the camera by the depth step of a pixel's shift,
    millimetres at grazing incidence: the box's walls and top edge stood out (table points 5 mm from its −y wall up to
    0.23 darker than the exact meshes; now 0.18). With an organized frame (one row per pixel, N = H·W, NaN where the ray
    returned nothing) a pixel left empty takes its *own* return's depth: only rays that returned get a depth, so a pixel
    that saw nothing (a face at grazing incidence, the unseen top of a box) stays empty and frees no space behind it.
    Otherwise an empty pixel takes the median of its neighbours only where at least 6 of the 8 have a point and they
    agree (spread ≤ 3 % of the depth): at a depth edge the median may be the far side, and a far depth in a pixel whose
    ray ended on the near side would free space inside the object. 0 where there is nothing.

    Args:
        points_camera_m: Shape (N, 3) [m], optical frame (z forward); non-finite rows are skipped.
        K: Intrinsics, shape (3, 3) [px].
        shape_hw: Image height and width [px].
    """
    p_all = np.asarray(points_camera_m, dtype=np.float64).reshape(-1, 3)
    h, w = shape_hw
    ok_rows = np.all(np.isfinite(p_all), axis=1) & (p_all[:, 2] > 0)
    p = p_all[ok_rows]
    uf = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    vf = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    u, v = np.round(uf).astype(np.int64), np.round(vf).astype(np.int64)
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix, z = v[ok] * w + u[ok], p[ok, 2]
    off2 = (uf[ok] - u[ok]) ** 2 + (vf[ok] - v[ok]) ** 2
    order = np.lexsort((z, off2, pix))  # per pixel: the point nearest its centre (a tie: the nearer one)
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    depth = np.full(h * w, np.inf)
    depth[pix[first]] = z[first]
    if p_all.shape[0] == h * w:  # organized: row r is pixel r's own ray
        own = ~np.isfinite(depth) & ok_rows
        depth[own] = p_all[own, 2]
    depth = depth.reshape(h, w)
    pad = np.pad(depth, 1, constant_values=np.inf)
    nb = np.stack([pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)])
    nb[~np.isfinite(nb)] = np.nan
    hole = ~np.isfinite(depth) & (np.sum(np.isfinite(nb), axis=0) >= 6)
    lo_m, hi_m = np.nanmin(nb[:, hole], axis=0), np.nanmax(nb[:, hole], axis=0)
    fill = np.flatnonzero(hole.ravel())[hi_m - lo_m <= 0.03 * lo_m]
    depth.ravel()[fill] = np.nanmedian(nb.reshape(9, -1)[:, fill], axis=0)
    depth[~np.isfinite(depth)] = 0.0
    return depth.astype(np.float32)


def poisson_mesh(
    points_m: FloatArray, normals: FloatArray, *, depth: int = 9, density_quantile: float = 0.02
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """A mesh of a cloud without camera poses: Poisson reconstruction (Open3D), low-density parts cut.

    Args:
        points_m: Shape (N, 3) [m].
        normals: Unit normals facing free space (towards the sensor), shape (N, 3).
        depth: Octree depth of the reconstruction.
        density_quantile: Vertices supported by fewer points than this quantile are removed (Poisson closes
            unseen space with invented surface; cutting it keeps only what the cloud supports).
    """
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, dtype=np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int32)


def _ray_scene(meshes: Sequence[tuple[FloatArray, npt.NDArray[np.int32]]]) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        if len(f):
            # open3d's stub of Tensor(np_array, dtype=None, device=None) drops the defaults: the calls are right.
            scene.add_triangles(
                o3d.core.Tensor(np.asarray(v, dtype=np.float32)),  # pyright: ignore[reportCallIssue]
                o3d.core.Tensor(np.asarray(f, dtype=np.uint32)),  # pyright: ignore[reportCallIssue]
            )
    return scene


@numba.njit(cache=True)
def _column_tops(tri_ij, tri_top, box_ij, box_top, nx, ny):  # pragma: no cover - compiled
    """Highest z per column: each triangle's and box's top entered into every column of its bounding box."""
    top = np.full((nx, ny), -np.inf)
    for src_ij, src_top in ((tri_ij, tri_top), (box_ij, box_top)):
        for n in range(src_top.shape[0]):
            for i in range(src_ij[n, 0, 0], src_ij[n, 1, 0] + 1):
                for j in range(src_ij[n, 0, 1], src_ij[n, 1, 1] + 1):
                    top[i, j] = max(top[i, j], src_top[n])
    return top


@numba.njit(cache=True)
def _ball_sees(
    sx, sy, sz, nx, ny, nz, cx, cy, cz, radius, horizons_r, top_r, n_sectors, reach_m
):  # pragma: no cover - compiled
    """Whether every lamp within ``radius`` of (cx, cy, cz) is above the point's horizon (then it sees them all).

    The whole ball must also lie in front of the point's own surface (normal (nx, ny, nz)): the horizons leave
    that surface out, so a lamp behind it is shadowed by it whatever the horizon says.

    Tested against the highest horizon of the sectors the ball spans (all of them when it stands over the
    point): the lowest corner of the ball over its farthest horizontal distance. ``top_r`` is the highest of
    all the point's sectors: a ball above it needs no sector looked up.
    """
    width = 2.0 * math.pi / n_sectors
    bx, by = cx - sx, cy - sy
    n_len = math.sqrt(nx * nx + ny * ny + nz * nz)
    if bx * nx + by * ny + (cz - sz) * nz <= radius * n_len:
        return False
    dist = math.sqrt(bx * bx + by * by)
    bxy = dist + radius
    bz = cz - sz - radius
    if bz <= 0.0 or bxy >= reach_m:
        return False
    if bz > top_r * bxy:
        return True
    top = 0.0
    if dist > radius + 1e-9:
        half = math.asin(radius / dist)
        az = math.atan2(by, bx) + math.pi
        for q in range(math.floor((az - half) / width), math.floor((az + half) / width) + 1):
            top = max(top, horizons_r[q % n_sectors])
    else:
        for q in range(n_sectors):
            top = max(top, horizons_r[q])
    return bz > top * bxy


@numba.njit(cache=True)
def _balls(lamps, first, stop):  # pragma: no cover - compiled
    """Centre (3,) and radius of the ball around lamps[first:stop]."""
    n = stop - first
    c = np.zeros(3)
    for m in range(first, stop):
        for j in range(3):
            c[j] += lamps[m, j] / n
    radius = 0.0
    for m in range(first, stop):
        radius = max(
            radius, math.sqrt((lamps[m, 0] - c[0]) ** 2 + (lamps[m, 1] - c[1]) ** 2 + (lamps[m, 2] - c[2]) ** 2)
        )
    return c, radius


@numba.njit(cache=True, parallel=True, nogil=True)
def _sky_pairs(lamps, starts, horizons, tops, rows, n_sectors, reach_m):  # pragma: no cover - compiled
    """Visibility settled by the horizons, per pair (point k, lamp m): (lit, behind the point's own surface).

    Both (K, M): a point's lamps side by side, as they are written here and read by the dose kernel. Pairs
    neither lit nor behind are resolved further (:func:`_resolve_pairs`).

    The lamps of one call lie close together along the path (an accumulator chunk): one test of the ball
    around them all settles most points at once; next, balls around groups of ``_GROUP`` consecutive lamps
    (a point beside an object often sees part of the chunk whole); then each lamp.
    """
    m_count, k_count = lamps.shape[0], rows.shape[0]
    width = 2.0 * math.pi / n_sectors
    c_all, r_all = _balls(lamps, 0, m_count)
    n_groups = (m_count + _GROUP - 1) // _GROUP
    centres = np.empty((n_groups, 3))
    radii = np.empty(n_groups)
    for g in range(n_groups):
        c, rad = _balls(lamps, g * _GROUP, min(m_count, (g + 1) * _GROUP))
        centres[g] = c
        radii[g] = rad
    out = np.zeros((k_count, m_count), dtype=np.bool_)
    back = np.zeros((k_count, m_count), dtype=np.bool_)
    for k in numba.prange(k_count):
        r = rows[k]
        sx, sy, sz = starts[r, 0], starts[r, 1], starts[r, 2]
        hz, top = horizons[r], tops[r]
        nx, ny, nz = starts[r, 3], starts[r, 4], starts[r, 5]
        if _ball_sees(sx, sy, sz, nx, ny, nz, c_all[0], c_all[1], c_all[2], r_all, hz, top, n_sectors, reach_m):
            for m in range(m_count):
                out[k, m] = True
            continue
        for g in range(n_groups):
            m0, m1 = g * _GROUP, min(m_count, (g + 1) * _GROUP)
            cx, cy, cz = centres[g, 0], centres[g, 1], centres[g, 2]
            if n_groups > 1 and _ball_sees(sx, sy, sz, nx, ny, nz, cx, cy, cz, radii[g], hz, top, n_sectors, reach_m):
                for m in range(m0, m1):
                    out[k, m] = True
                continue
            for m in range(m0, m1):
                dx = lamps[m, 0] - sx
                dy = lamps[m, 1] - sy
                dz = lamps[m, 2] - sz
                if dx * nx + dy * ny + dz * nz <= 0.0:
                    back[k, m] = True  # behind the point's own surface: shadowed by it, no ray needed
                    continue
                dxy = math.sqrt(dx * dx + dy * dy)
                if dz <= 0.0 or dxy >= reach_m:
                    continue
                if dxy < 1e-9:
                    out[k, m] = hz[0] < np.inf
                    continue
                q = math.floor((math.atan2(dy, dx) + math.pi) / width) % n_sectors
                out[k, m] = dz / dxy > hz[q]
    return out, back


FACING_AWAY_COS = 0.3
"""A camera is behind a surface point when the cosine between the point's normal and the direction to it is
below minus this."""


class MeshOccluder:
    """Shadow test against a triangle mesh (the ``Occluder`` protocol of ``app.dose.irradiance``).

    A point is lit by a lamp position when the segment from just off the point's own surface — the point
    moved onto the mesh along the nearest triangle's normal, then ``start_offset_m`` along the ray — to the
    lamp meets no triangle or solid box (Open3D ``RaycastingScene``, Embree). Most pairs are settled without a
    ray: each point gets a horizon over a height map of the mesh and the solid (the highest point over each
    ``cell_m`` column; rise over distance in ``n_sectors`` azimuth sectors within ``reach_m``), and a lamp
    above its sector's horizon sees the point. Columns rising less than ``clearance_m`` above the ray's start
    are the point's own surface and do not count for the horizon (the ray cast never ignores anything). The
    rest: the blocker that last shadowed the point, a march over the columns and the solid voxels, and only
    then Embree.
    """

    def __init__(
        self,
        vertices_m: FloatArray,
        triangles: npt.NDArray[np.int32],
        *,
        start_offset_m: float = 0.003,
        snap_max_m: float = 0.02,
        cell_m: float = 0.005,
        reach_m: float = 0.35,
        n_sectors: int = 64,
        clearance_m: float = 0.004,
        solid_voxels: tuple[npt.NDArray[np.bool_], FloatArray, float] | None = None,
        viewpoint_m: FloatArray | None = None,
    ) -> None:
        """Create the occluder.

        Args:
            vertices_m: Shape (P, 3) [m], world frame.
            triangles: Shape (F, 3) vertex indices; each triangle's normal (right-handed) faces free space.
            start_offset_m: How far along itself, from the point's place on the mesh, a ray starts [m].
            snap_max_m: A point farther than this from the mesh is not snapped onto it [m].
            cell_m: Column size of the height map behind the horizons [m].
            reach_m: Horizontal reach of the horizons [m]; lamps farther away are always ray cast.
            n_sectors: Azimuth sectors of the horizons.
            clearance_m: Columns rising less than this above a ray's start do not count for its horizon [m].
            solid_voxels: Space that blocks rays but that points are not snapped to (the space no camera ray
                passed, :func:`app.world.space_carving.occluded_voxels`): occupancy (nx, ny, nz), the grid's
                origin (3,) [m] and voxel edge [m].
            viewpoint_m: Where the sensor stood, shape (3,), or every camera position of the scan (V, 3) [m]:
                a point's surface faces the side it was seen from (a noisy point just under a surface snaps to
                the sheet's back; its normal is turned to the seen side). With cameras on both sides of a
                surface, the side from which a camera's line of sight to the point is free (on the mesh).
        """
        v = np.ascontiguousarray(vertices_m, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
        if f.shape[0] == 0:
            raise InputError("the occluder's mesh has no triangles")
        if not (start_offset_m > 0 and cell_m > 0 and reach_m > 0 and n_sectors >= 4 and clearance_m >= 0):
            raise InputError(
                "need start_offset_m > 0, cell_m > 0, reach_m > 0, n_sectors ≥ 4, clearance_m ≥ 0; got"
                f" {start_offset_m}, {cell_m}, {reach_m}, {n_sectors}, {clearance_m}"
            )
        self.vertices_m, self.triangles = v, f
        self.start_offset_m, self.snap_max_m = float(start_offset_m), float(snap_max_m)
        self.cell_m, self.reach_m, self.n_sectors = float(cell_m), float(reach_m), int(n_sectors)
        self.clearance_m = float(clearance_m)
        self.viewpoint_m = None if viewpoint_m is None else np.asarray(viewpoint_m, dtype=np.float64)
        self._eyes = None if self.viewpoint_m is None else distinct_eyes(self.viewpoint_m)
        self._surface = _ray_scene([(v, f)])
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 × area: area-weighted
        # Σ of each vertex's triangles' normals, added corner by corner in triangle order (as np.add.at did, 5x slower)
        corners, weights = f.T.reshape(-1), np.tile(fn, (3, 1))
        vn = np.column_stack([np.bincount(corners, weights=weights[:, a], minlength=v.shape[0]) for a in range(3)])
        self._vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
        self._solid, self._solid_origin_m, self._solid_voxel_m = _cropped(solid_voxels)
        self.solid_boxes_m = solid_boxes(self._solid, self._solid_origin_m, self._solid_voxel_m)
        self._solid_top_z = column_tops_m(self._solid, self._solid_origin_m, self._solid_voxel_m)
        self._origin, self._top_z = self._height_map()  # exact column tops: horizons need no growth
        self._z_ceiling_m = float(np.max(self._top_z[np.isfinite(self._top_z)]))
        self._keys = np.empty(0, dtype=np.int64)
        self._starts = np.empty((0, 6))
        self._blockers = np.empty(0, dtype=np.int64)
        self._horizons = np.empty((0, self.n_sectors), dtype=np.float32)
        self._tops = np.empty(0, dtype=np.float32)
        self._lock = threading.Lock()
        self.pairs_cast = 0
        self.pairs_total = 0

    @property
    def solid_voxels(self) -> tuple[npt.NDArray[np.bool_], FloatArray, float]:
        """The solid as the constructor takes it: occupancy, the grid's origin (3,) [m] and voxel edge [m].

        Cut to its solid voxels' bounding box; cutting it again changes nothing, bit for bit.
        """
        return self._solid, self._solid_origin_m, self._solid_voxel_m

    @property
    def triangle_count(self) -> int:
        """Triangles of the mesh."""
        return int(self.triangles.shape[0])

    def _height_map(self) -> tuple[FloatArray, FloatArray]:
        """The highest point of the mesh and the solid over each column.

        Exact: each triangle and box enters every column its bounding box touches, with its highest z.
        """
        b = self.solid_boxes_m
        pts = np.vstack([self.vertices_m, b[:, 0], b[:, 1]])
        lo = pts.min(axis=0) - 2 * self.cell_m
        nx, ny = np.floor((pts[:, :2] - lo[:2]) / self.cell_m).astype(np.int64).max(axis=0) + 3
        tri = self.vertices_m[self.triangles]
        tri_ij = np.floor((np.stack([tri.min(axis=1), tri.max(axis=1)], axis=1)[:, :, :2] - lo[:2]) / self.cell_m)
        box_ij = np.floor((b[:, :, :2] - lo[:2]) / self.cell_m).astype(np.int64)
        tops = _column_tops(
            tri_ij.astype(np.int64), np.ascontiguousarray(tri[:, :, 2].max(axis=1)), box_ij,
            np.ascontiguousarray(b[:, 1, 2]), int(nx), int(ny),
        )  # fmt: skip
        return lo, tops

    def ray_starts_m(self, points_m: npt.ArrayLike) -> FloatArray:
        """Each point on its surface: moved onto the mesh along the nearest triangle's normal, shape (K, 3) [m].

        A point farther than ``snap_max_m`` from the mesh stays where it is.
        """
        return self._snap(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))[:, :3]

    def _snap(self, p: FloatArray) -> FloatArray:
        """(K, 6): the point on its surface and the surface's unit normal there (+z for unsnapped points)."""
        q = self._surface.compute_closest_points(o3d.core.Tensor(p.astype(np.float32)))  # pyright: ignore[reportCallIssue]
        near = q["points"].numpy().astype(np.float64)
        # The vertex normals (area-weighted over each vertex's triangles) interpolated: one noisy triangle's
        # own normal can lean 50° on a flat table.
        tri = self.triangles[q["primitive_ids"].numpy().astype(np.int64)]
        uv = q["primitive_uvs"].numpy().astype(np.float64)
        w = np.column_stack([1.0 - uv.sum(axis=1), uv])
        n = np.einsum("kj,kji->ki", w, self._vertex_normals[tri])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        if self._eyes is not None:  # a fragment seen from behind (a noisy point under the sheet)
            n *= np.where(self._seen_from_behind(near, n), -1.0, 1.0)[:, None]
        # Along the normal only: moving to the nearest point of a slightly rounded foot would pull a point
        # towards the wall by millimetres.
        out = p + np.einsum("ij,ij->i", near - p, n)[:, None] * n
        far = np.linalg.norm(near - p, axis=1) > self.snap_max_m
        out[far] = p[far]
        n[far] = (0.0, 0.0, 1.0)
        return np.hstack([out, n])

    def _seen_from_behind(self, near: FloatArray, n: FloatArray) -> npt.NDArray[np.bool_]:
        """Whether each surface point (K, 3), normal n (K, 3), was seen from its back: turn its normal.

        Every camera behind it (one camera: behind it); or, with cameras on both sides, none in front
        with a free line of sight (the mesh, from 4 mm off the surface) and one behind with one.
        """
        assert self._eyes is not None
        # A camera is behind only when the normal faces clearly away from it: a face the camera returned faces
        # it within the largest incidence (cos 75° = 0.26), and a grazing face's normal, leaning ±30° on the
        # TSDF's staircase, crosses 0 (with one camera, the rule at 0 turned 393 of the demo table's 21 541
        # samples face down: every lamp above them was "behind their own surface").
        side = np.stack([np.einsum("ij,ij->i", e - near, n) > -FACING_AWAY_COS * np.linalg.norm(e - near, axis=1)
                         for e in self._eyes], axis=1)  # fmt: skip  # (K, V)
        out = ~np.any(side, axis=1)
        both = np.flatnonzero(np.any(side, axis=1) & ~np.all(side, axis=1))
        if both.size:
            k, e = np.nonzero(np.ones((both.size, self._eyes.shape[0]), dtype=bool))
            front = side[both[k], e]
            o = near[both[k]] + np.where(front, 0.004, -0.004)[:, None] * n[both[k]]
            rays = np.hstack([o, self._eyes[e] - o]).astype(np.float32)
            hit = self._surface.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # pyright: ignore[reportCallIssue]
            sees = (~(hit < 1.0)).reshape(both.size, -1)
            front = front.reshape(both.size, -1)
            out[both] = ~np.any(sees & front, axis=1) & np.any(sees & ~front, axis=1)
        return out

    def _table(
        self, points_m: FloatArray
    ) -> tuple[
        npt.NDArray[np.int64], FloatArray, npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.int64]
    ]:
        """(rows, ray starts, horizons, each row's highest horizon, last blockers) for the points.

        Unseen points' rows are added first (one snapshot).
        """
        keys = point_keys(points_m)  # points are recognised again by their coordinates, as in the voxel occluder
        with self._lock:
            idx, known = find_keys(self._keys, keys)
            if not np.all(known):
                new_keys, first = np.unique(keys[~known], return_index=True)
                fresh_pts = points_m[~known][first]
                starts = self._snap(fresh_pts)
                hz = point_horizons(
                    self._top_z, self._origin, self.cell_m, np.ascontiguousarray(starts[:, :3]), self.n_sectors,
                    self.reach_m, self.clearance_m, 0.0,
                )  # fmt: skip
                if self._tops.shape[0] != self._horizons.shape[0]:  # a stored table put in
                    self._tops = np.ascontiguousarray(self._horizons.max(axis=1, initial=0.0))
                # The new rows go in where their keys sort (one merge, no sort of the whole table); the old
                # rows' highest horizons are kept, the new ones' computed.
                keys_all = np.concatenate([self._keys, new_keys])
                order = np.argsort(keys_all, kind="stable")
                self._keys = keys_all[order]
                self._starts = np.concatenate([self._starts, starts])[order]
                self._horizons = np.concatenate([self._horizons, hz])[order]
                self._tops = np.concatenate([self._tops, hz.max(axis=1, initial=0.0)])[order]
                self._blockers = np.concatenate([self._blockers, np.full(len(hz), -1, np.int64)])[order]
                idx = np.searchsorted(self._keys, keys)
            if self._tops.shape[0] != self._horizons.shape[0]:  # a stored table put in
                self._tops = np.ascontiguousarray(self._horizons.max(axis=1, initial=0.0))
            return idx, self._starts, self._horizons, self._tops, self._blockers

    def prepare(self, points_m: npt.ArrayLike) -> None:
        """Make the table rows (ray start, normal, horizons) of all the points not seen yet, in one batch.

        An accumulator asks this of its whole surface before its first lamp pose: the chunks' queries then
        find every row made, instead of each chunk adding its few hundred new rows to the sorted table (a
        copy of the whole table each time: 1.5 s of a 2.4 s dose map on a freshly sampled demo table).
        """
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        if pts.shape[0]:
            self._table(pts)

    def visible(self, lamp_positions_m: npt.ArrayLike, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether the segment from just off each point's surface to each lamp position is free.

        Args:
            lamp_positions_m: Shape (M, 3) [m], world frame.
            points_m: Shape (K, 3) [m], world frame.

        Returns:
            Shape (M, K): True where point k is lit by lamp position m.
        """
        lamps = np.ascontiguousarray(np.asarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3))
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        if pts.shape[0] == 0 or lamps.shape[0] == 0:
            return np.ones((lamps.shape[0], pts.shape[0]), dtype=bool)
        rows, starts, horizons, tops, blockers = self._table(pts)
        out, back = _sky_pairs(lamps, starts, horizons, tops, rows, self.n_sectors, self.reach_m)  # (K, M)
        pair_k, pair_m = np.nonzero(~(out | back))
        self.pairs_total += out.size
        if pair_m.size:
            origin, seg, status, voxel = _resolve_pairs(
                lamps, starts, rows, pair_m, pair_k, blockers, self.clearance_m, self.start_offset_m,
                self.vertices_m, self.triangles, self._top_z, self._origin, self.cell_m,
                self._z_ceiling_m, self._solid, self._solid_top_z, self._solid_origin_m, self._solid_voxel_m,
            )  # fmt: skip
            in_solid = np.flatnonzero(voxel >= 0)
            blockers[rows[pair_k[in_solid]]] = self.triangles.shape[0] + voxel[in_solid]
            rest = np.flatnonzero(status == 2)
            self.pairs_cast += rest.size
            free, tri = self._cast_segments(origin[rest], seg[rest])
            lit = status == 0
            lit[rest] = free
            out[pair_k, pair_m] = lit
            hit = rest[~free]
            blockers[rows[pair_k[hit]]] = tri[~free]  # a point's last lamp in the chunk that was shadowed
        return out.T

    def visible_exact(self, lamp_positions_m: npt.ArrayLike, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Reference for :meth:`visible`: every pair ray cast, no horizon shortcut and no blocker memory."""
        lamps = np.asarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3)
        starts = self._snap(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        m, k = np.meshgrid(np.arange(lamps.shape[0]), np.arange(starts.shape[0]), indexing="ij")
        st, lm = starts[k.ravel()], lamps[m.ravel()]
        front = np.einsum("ij,ij->i", lm - st[:, :3], st[:, 3:]) > 0  # behind its own surface: shadowed by it
        return (front & self._cast(st, lm)).reshape(m.shape)

    def _segments(self, starts: FloatArray, lamps_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The tested segments (origin, origin → lamp) from the starts (K, 6: point on its surface, normal).

        A segment begins where it has risen ``clearance_m`` off the point's surface (along its normal; at
        least ``start_offset_m``, at most 1 cm along the ray): the point's own surface, noise included,
        never shadows it — the horizons' rule too.
        """
        o, n = starts[:, :3], starts[:, 3:]
        d = lamps_m - o
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        u = d / length[:, None]
        rise = np.einsum("ij,ij->i", u, n)
        with np.errstate(divide="ignore"):
            t0 = np.clip(np.where(rise > 0, self.clearance_m / rise, 0.0), self.start_offset_m, 0.01)
        start = o + np.minimum(t0, 0.5 * length)[:, None] * u
        return np.ascontiguousarray(start), np.ascontiguousarray(lamps_m - start)

    def _cast_segments(
        self, origin: FloatArray, seg: FloatArray
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]]:
        """(free of the mesh, the hit triangle's index) per segment, by Embree (the solid is walked apart)."""
        rays = np.hstack([origin, seg]).astype(np.float32)
        hit = self._surface.cast_rays(o3d.core.Tensor(rays), nthreads=numba.get_num_threads())  # pyright: ignore[reportCallIssue]
        return ~(hit["t_hit"].numpy() < 1.0), hit["primitive_ids"].numpy().astype(np.int64)

    def _cast(self, starts: FloatArray, lamps_m: FloatArray) -> npt.NDArray[np.bool_]:
        """True where the segment from the start (K, 6) to the lamp meets neither the mesh nor a solid voxel."""
        origin, seg = self._segments(starts, lamps_m)
        solid = _solid_blockers(origin, seg, self._solid, self._solid_top_z, self._solid_origin_m, self._solid_voxel_m)
        return self._cast_segments(origin, seg)[0] & (solid < 0)


@numba.njit(cache=True)
def _hits_blocker(ox, oy, oz, dx, dy, dz, t, v, f, solid, solid_lo, voxel_m):  # pragma: no cover - compiled
    """Whether the segment o + s·d, 0 < s < 1, crosses its remembered blocker t (−1: none).

    A blocker below ``f.shape[0]`` is a mesh triangle (Möller–Trumbore); above, the solid voxel of flat index
    t − ``f.shape[0]`` (``(i·ny + j)·nz + k``), tested whole (slab test): a segment that meets a solid voxel's
    volume is blocked by it, as the walk over the solid (``segment_blocker``) finds.
    """
    if t < 0:
        return False
    n_tri = f.shape[0]
    if t >= n_tri:
        _, sy, sz = solid.shape
        return segment_hits_voxel(solid_lo, voxel_m, sy, sz, t - n_tri, ox, oy, oz, dx, dy, dz, 0.0, 1.0)
    a, bb, cc = f[t, 0], f[t, 1], f[t, 2]
    e1x, e1y, e1z = v[bb, 0] - v[a, 0], v[bb, 1] - v[a, 1], v[bb, 2] - v[a, 2]
    e2x, e2y, e2z = v[cc, 0] - v[a, 0], v[cc, 1] - v[a, 1], v[cc, 2] - v[a, 2]
    px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    if abs(det) < 1e-15:
        return False
    inv = 1.0 / det
    sx, sy, sz = ox - v[a, 0], oy - v[a, 1], oz - v[a, 2]
    uu = (sx * px + sy * py + sz * pz) * inv
    if uu < 0.0 or uu > 1.0:
        return False
    qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
    vv = (dx * qx + dy * qy + dz * qz) * inv
    if vv < 0.0 or uu + vv > 1.0:
        return False
    tt = (e2x * qx + e2y * qy + e2z * qz) * inv
    return 0.0 < tt < 1.0


def _cropped(
    solid_voxels: tuple[npt.NDArray[np.bool_], FloatArray, float] | None,
) -> tuple[npt.NDArray[np.bool_], FloatArray, float]:
    """The occupancy grid cut to the bounding box of its solid voxels (an empty 1-voxel grid for none)."""
    if solid_voxels is None or not np.any(solid_voxels[0]):
        return np.zeros((1, 1, 1), dtype=bool), np.zeros(3), 1.0
    solid, origin_m, voxel_m = solid_voxels
    # The bounds from each axis's projection: np.argwhere listed every solid voxel's index (0.9 s on the demo).
    spans = [np.flatnonzero(np.any(solid, axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
    lo = np.array([s[0] for s in spans])
    hi = np.array([s[-1] for s in spans]) + 1
    grid = np.ascontiguousarray(solid[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]])
    return grid, np.asarray(origin_m, dtype=np.float64) + lo * float(voxel_m), float(voxel_m)


@numba.njit(cache=True)
def _march(ox, oy, oz, dx, dy, dz, top, top_lo, cell_m, ceiling_m):  # pragma: no cover - compiled
    """One segment o + s·d: (0, 1) lit (above every column it crosses), or (2, s₀): it may meet something past s₀.

    Rising segments only (others: (2, 0)). The columns crossed are walked exactly (2D Amanatides–Woo); a rising
    segment is lowest where it enters a column, and nothing reaches above that column's top (the mesh's and the
    solid's); past ``ceiling_m`` (the highest top) nothing is left to hit. s₀ is where it enters the first column
    it does not clear: nothing lies on it before.
    """
    if dz <= 0.0:
        return 2, 0.0
    if oz > ceiling_m:
        return 0, 1.0
    nx, ny = top.shape
    t_end = min(1.0, (ceiling_m - oz) / dz)
    ci = math.floor((ox - top_lo[0]) / cell_m)
    cj = math.floor((oy - top_lo[1]) / cell_m)
    step_i = 1 if dx > 0.0 else -1
    step_j = 1 if dy > 0.0 else -1
    big = 1e30
    t_max_i = ((top_lo[0] + (ci + (1 if step_i > 0 else 0)) * cell_m) - ox) / dx if abs(dx) > 1e-15 else big
    t_max_j = ((top_lo[1] + (cj + (1 if step_j > 0 else 0)) * cell_m) - oy) / dy if abs(dy) > 1e-15 else big
    t_delta_i = cell_m / abs(dx) if abs(dx) > 1e-15 else big
    t_delta_j = cell_m / abs(dy) if abs(dy) > 1e-15 else big
    t_in = 0.0
    while t_in < t_end:
        t_out = min(t_max_i, t_max_j, t_end)
        if 0 <= ci < nx and 0 <= cj < ny and not oz + t_in * dz > top[ci, cj]:
            return 2, t_in
        if t_max_i < t_max_j:
            ci += step_i
            t_max_i += t_delta_i
        else:
            cj += step_j
            t_max_j += t_delta_j
        t_in = t_out
    return 0, 1.0


@numba.njit(cache=True, parallel=True, nogil=True)
def _resolve_pairs(lamps, starts, rows, pair_m, pair_k, blockers, clearance_m, start_offset_m, v, f, top,
                   top_lo, cell_m, ceiling_m, solid, solid_top, solid_lo, voxel_m):  # fmt: skip  # pragma: no cover
    """Per undecided pair: its segment, 0 lit / 1 blocked / 2 to be ray cast, and the solid voxel blocking it.

    The segment as ``MeshOccluder._segments``; 2: to be ray cast against the mesh; the voxel −1 where none
    was found.

    Shadows move little between lamp poses: first the blocker that last shadowed the point; then the march
    over the height map (:func:`_march`); then, from where the march stopped, the walk through the solid voxels
    (``segment_blocker``, the voxel occluder's). Embree is given the mesh alone: the 1.6 M faces of the demo's
    solid boxes cost 1.1 s of BVH build (holding the GIL) in every new process.
    """
    n = pair_m.shape[0]
    origin = np.empty((n, 3))
    seg = np.empty((n, 3))
    status = np.empty(n, dtype=np.int8)
    voxel = np.full(n, -1, dtype=np.int64)
    for i in numba.prange(n):
        r = rows[pair_k[i]]
        m = pair_m[i]
        px, py, pz = starts[r, 0], starts[r, 1], starts[r, 2]
        dx, dy, dz = lamps[m, 0] - px, lamps[m, 1] - py, lamps[m, 2] - pz
        length = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
        ux, uy, uz = dx / length, dy / length, dz / length
        rise = ux * starts[r, 3] + uy * starts[r, 4] + uz * starts[r, 5]
        t0 = clearance_m / rise if rise > 0.0 else 0.0
        t0 = min(max(t0, start_offset_m), 0.01, 0.5 * length)
        ox, oy, oz = px + t0 * ux, py + t0 * uy, pz + t0 * uz
        sx, sy, sz = lamps[m, 0] - ox, lamps[m, 1] - oy, lamps[m, 2] - oz
        origin[i, 0], origin[i, 1], origin[i, 2] = ox, oy, oz
        seg[i, 0], seg[i, 1], seg[i, 2] = sx, sy, sz
        if _hits_blocker(ox, oy, oz, sx, sy, sz, blockers[r], v, f, solid, solid_lo, voxel_m):
            status[i] = 1
            continue
        status[i], t_from = _march(ox, oy, oz, sx, sy, sz, top, top_lo, cell_m, ceiling_m)
        if status[i] == 2:  # the solid, from a voxel before where the march stopped (rounding spared)
            length = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
            start = max(0.0, t_from * length - voxel_m)
            voxel[i] = segment_blocker(solid, solid_top, solid_lo, voxel_m, ox, oy, oz, sx / length, sy / length,
                                       sz / length, start, length)  # fmt: skip
            if voxel[i] >= 0:
                status[i] = 1
    return origin, seg, status, voxel


@numba.njit(cache=True, parallel=True, nogil=True)
def _solid_blockers(origin, seg, solid, solid_top, lo, voxel_m):  # pragma: no cover - compiled
    """The first solid voxel (flat index, −1: none) on each segment (origin (n, 3), origin → end (n, 3))."""
    out = np.empty(origin.shape[0], dtype=np.int64)
    for i in numba.prange(origin.shape[0]):
        length = max(math.sqrt(seg[i, 0] ** 2 + seg[i, 1] ** 2 + seg[i, 2] ** 2), 1e-12)
        out[i] = segment_blocker(solid, solid_top, lo, voxel_m, origin[i, 0], origin[i, 1], origin[i, 2],
                                 seg[i, 0] / length, seg[i, 1] / length, seg[i, 2] / length, 0.0, length)  # fmt: skip
    return out


FINE_TSDF_FRAMES = 8
"""Frames per camera pose from which the fine TSDF settings are used (:func:`tsdf_settings_m`)."""


def frames_per_pose(Ts_world_camera: FloatArray) -> int:
    """How many depth images the least-seen camera pose of a scan has (poses equal within 1 µm and 1 µrad)."""
    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 16)
    _, counts = np.unique(np.round(Ts * 1e6).astype(np.int64), axis=0, return_counts=True)
    return int(counts.min())


def tsdf_settings_m(Ts_world_camera: FloatArray) -> tuple[float, float]:
    """(TSDF voxel edge, truncation) [m] for a scan: finer where every pose was held for several frames.

    Measured on the demo (lit fraction of table points next to the box and the mug against the exact meshes,
    tests/test_shadows.py): one frame per pose needs 10 mm of truncation to keep the mug's 12 mm handle whole
    (4 mm voxels; table points 5 mm from the box 0.20 darker than the truth); 8 frames per pose average the
    noise down so that 2 mm voxels and 3 mm hold the handle and resolve the walls and the top edge (0.045).
    4 frames with those settings: 0.07.
    """
    if frames_per_pose(Ts_world_camera) >= FINE_TSDF_FRAMES:
        return 0.002, 0.003
    return 0.004, 0.010


def occluder_from_depth(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    *,
    voxel_m: float | None = None,
    trunc_m: float | None = None,
    near_m: float = 1.6,
) -> MeshOccluder:
    """The mesh occluder of a scan with known camera poses: TSDF surface plus the space seen only behind it.

    Args:
        depth_images_m: One depth image per view, shape (H, W) [m], 0 where no return.
        K: Intrinsics, shape (3, 3) [px].
        Ts_world_camera: Optical-frame poses, shape (V, 4, 4) (a pose held for several frames repeats).
        voxel_m: TSDF voxel edge [m]; by default :func:`tsdf_settings_m`'s.
        trunc_m: TSDF truncation [m]; by default :func:`tsdf_settings_m`'s.
        near_m: Surfaces are fused, and space carved, from the returns nearer than this (the work space) [m].
    """
    from app.world.space_carving import occluded_voxels

    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    auto_voxel_m, auto_trunc_m = tsdf_settings_m(Ts)
    voxel_m = auto_voxel_m if voxel_m is None else voxel_m
    trunc_m = auto_trunc_m if trunc_m is None else trunc_m
    v, f = fused_mesh(depth_images_m, K, Ts, voxel_m=voxel_m, trunc_m=trunc_m, max_depth_m=near_m)  # in a child process
    near = []
    for depth, T in zip(depth_images_m, Ts, strict=True):
        vv, uu = np.nonzero((depth > 0) & (depth < near_m))
        z = depth[vv, uu].astype(np.float64)
        cam = np.stack([(uu - K[0, 2]) / K[0, 0] * z, (vv - K[1, 2]) / K[1, 1] * z, z], axis=1)
        near.append(cam @ T[:3, :3].T + T[:3, 3])
    pts = np.vstack(near)
    bounds = np.array([pts.min(axis=0) - 0.02, pts.max(axis=0) + 0.02])
    solid, origin, res = occluded_voxels(depth_images_m, K, Ts, bounds)
    # Solid under the *lowest* seen surface of its column only matters to rays that came up through that
    # surface: dropped (the space under the table is all unseen; keeping it would triple the triangles for
    # nothing). Not under the highest: the space between a seen overhang (a mug's handle, a box's top seen
    # at its edge) and the table under it is what shadows the table there.
    ij = np.floor((v[:, :2] - origin[:2]) / res).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < solid.shape[:2]), axis=1)
    bottom = np.full(solid.shape[:2], -np.inf)
    lowest = np.full(solid.shape[:2], np.inf)
    np.minimum.at(lowest, (ij[ok, 0], ij[ok, 1]), v[ok, 2])
    bottom = np.where(np.isfinite(lowest), lowest, -np.inf)
    z = origin[2] + (np.arange(solid.shape[2]) + 0.5) * res
    solid &= ~(z[None, None, :] < bottom[:, :, None] - res)
    return MeshOccluder(v, f, solid_voxels=(solid, origin, res), viewpoint_m=Ts[:, :3, 3].copy())
