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
from app.exceptions import CloudError, InputError
from app.world.occluder import find_keys, point_keys
from app.world.voxel_raycast import point_horizons

FloatArray = npt.NDArray[np.float64]


def depth_image_from_points(
    points_camera_m: FloatArray, K: FloatArray, shape_hw: tuple[int, int]
) -> npt.NDArray[np.float32]:
    """A depth image [m] from points in a camera's optical frame: each point into its pixel, nearest wins.

    Keeps the points' lateral noise (a frame's own depth image would drop it). 0 where no point lands.

    Args:
        points_camera_m: Shape (N, 3) [m], optical frame (z forward); non-finite rows are skipped.
        K: Intrinsics, shape (3, 3) [px].
        shape_hw: Image height and width [px].
    """
    p = np.asarray(points_camera_m, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1) & (p[:, 2] > 0)]
    h, w = shape_hw
    u = np.round(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(np.int64)
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    depth = np.full(h * w, np.inf)
    np.minimum.at(depth, v[ok] * w + u[ok], p[ok, 2])
    depth = depth.reshape(h, w)
    # The lateral noise leaves some pixels without a point and gives others two; a pixel left empty takes the
    # median of its neighbours that have one (the TSDF would otherwise see a sieve: no update where it projects).
    pad = np.pad(depth, 1, constant_values=np.inf)
    nb = np.stack([pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)])
    nb[~np.isfinite(nb)] = np.nan
    hole = ~np.isfinite(depth) & (np.sum(np.isfinite(nb), axis=0) >= 3)
    depth[hole] = np.nanmedian(nb[:, hole], axis=0)
    depth[~np.isfinite(depth)] = 0.0
    return depth.astype(np.float32)


def tsdf_mesh(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    *,
    voxel_m: float = 0.004,
    trunc_m: float = 0.015,
    max_depth_m: float = 2.5,
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """Fuse depth frames with known camera poses into a TSDF (Open3D) and extract its triangle mesh.

    Args:
        depth_images_m: One depth image per view, shape (H, W) [m], 0 where missing.
        K: Intrinsics shared by the views, shape (3, 3) [px].
        Ts_world_camera: Optical-frame poses, shape (V, 4, 4).
        voxel_m: TSDF voxel edge [m].
        trunc_m: Truncation distance of the signed distance [m].
        max_depth_m: Returns farther than this are ignored [m].

    Returns:
        Vertices (P, 3) [m] and triangles (F, 3), world frame, each triangle's normal facing free space.
    """
    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    if len(depth_images_m) != len(Ts) or len(Ts) == 0:
        raise InputError(f"need one camera pose per depth image; got {len(depth_images_m)} images, {len(Ts)} poses")
    res = 8
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(o3d.core.float32, o3d.core.float32),
        attr_channels=((1), (1)),
        voxel_size=voxel_m,
        block_resolution=res,
        block_count=200_000,
    )
    K_t = o3d.core.Tensor(np.asarray(K, dtype=np.float64))  # pyright: ignore[reportCallIssue]
    mult = trunc_m / voxel_m
    for depth, T in zip(depth_images_m, Ts, strict=True):
        image = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth, dtype=np.float32)))  # pyright: ignore[reportCallIssue]
        E = o3d.core.Tensor(np.linalg.inv(T))  # pyright: ignore[reportCallIssue]
        blocks = grid.compute_unique_block_coordinates(image, K_t, E, 1.0, max_depth_m, trunc_voxel_multiplier=mult)
        grid.integrate(blocks, image, K_t, E, 1.0, max_depth_m, mult)
    mesh = grid.extract_triangle_mesh(weight_threshold=0.5).to_legacy()
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int32)
    if f.shape[0] == 0:
        raise CloudError("the depth frames fused into an empty surface (no returns within range?)")
    return v, _facing_cameras(v, f, Ts[:, :3, 3])


def _facing_cameras(v: FloatArray, f: npt.NDArray[np.int32], eyes_m: FloatArray) -> npt.NDArray[np.int32]:
    """The triangles wound so that their normals face the cameras (the side that was seen is free space)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    to_eye = eyes_m.mean(axis=0) - v[f].mean(axis=1)
    if float(np.sum(np.einsum("ij,ij->i", n, to_eye) > 0)) < 0.5 * f.shape[0]:
        f = f[:, ::-1].copy()
    return np.ascontiguousarray(f)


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
def _grown_tops(ij, z, nx, ny):  # pragma: no cover - compiled
    """Highest z per column, then the highest of each column's 3×3 neighbourhood."""
    top = np.full((nx, ny), -np.inf)
    for n in range(z.shape[0]):
        i, j = ij[n, 0], ij[n, 1]
        top[i, j] = max(top[i, j], z[n])
    out = top.copy()
    for i in range(1, nx - 1):
        for j in range(1, ny - 1):
            m = top[i, j]
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    m = max(m, top[i + di, j + dj])
            out[i, j] = m
    return out


@numba.njit(cache=True, parallel=True)
def _sky_pairs(lamps, starts, horizons, rows, n_sectors, reach_m):  # pragma: no cover - compiled
    """Visibility settled by the horizons, per pair (lamp m, point k): (lit, behind the point's own surface).

    Pairs neither lit nor behind are ray cast.

    The lamps of one call lie close together (an accumulator chunk): one test of the ball around them
    against the point's highest horizon settles most points for all of them at once.
    """
    m_count, k_count = lamps.shape[0], rows.shape[0]
    width = 2.0 * math.pi / n_sectors
    cx, cy, cz = 0.0, 0.0, 0.0
    for m in range(m_count):
        cx += lamps[m, 0] / m_count
        cy += lamps[m, 1] / m_count
        cz += lamps[m, 2] / m_count
    radius = 0.0
    for m in range(m_count):
        radius = max(radius, math.sqrt((lamps[m, 0] - cx) ** 2 + (lamps[m, 1] - cy) ** 2 + (lamps[m, 2] - cz) ** 2))
    out = np.zeros((m_count, k_count), dtype=np.bool_)
    back = np.zeros((m_count, k_count), dtype=np.bool_)
    for k in numba.prange(k_count):
        r = rows[k]
        sx, sy, sz = starts[r, 0], starts[r, 1], starts[r, 2]
        top = 0.0
        for q in range(n_sectors):
            top = max(top, horizons[r, q])
        bx, by = cx - sx, cy - sy
        bxy = math.sqrt(bx * bx + by * by) + radius
        bz = cz - sz - radius
        if bz > 0.0 and bxy < reach_m and bz > top * bxy:
            for m in range(m_count):
                out[m, k] = True
            continue
        nx, ny, nz = starts[r, 3], starts[r, 4], starts[r, 5]
        for m in range(m_count):
            dx = lamps[m, 0] - sx
            dy = lamps[m, 1] - sy
            dz = lamps[m, 2] - sz
            if dx * nx + dy * ny + dz * nz <= 0.0:
                back[m, k] = True  # behind the point's own surface: shadowed by it, no ray needed
                continue
            dxy = math.sqrt(dx * dx + dy * dy)
            if dz <= 0.0 or dxy >= reach_m:
                continue
            if dxy < 1e-9:
                out[m, k] = horizons[r, 0] < np.inf
                continue
            s = int(math.floor((math.atan2(dy, dx) + math.pi) / width)) % n_sectors
            out[m, k] = dz / dxy > horizons[r, s]
    return out, back


class MeshOccluder:
    """Shadow test against a triangle mesh (the ``Occluder`` protocol of ``app.dose.irradiance``).

    A point is lit by a lamp position when the segment from just off the point's own surface — the point
    moved onto the mesh along the nearest triangle's normal, then ``start_offset_m`` along the ray — to the
    lamp meets no triangle (Open3D ``RaycastingScene``, Embree). Most pairs are settled without a ray: each point gets
    a horizon over a height map of the mesh (the highest mesh point per ``cell_m`` column, grown by one
    column; rise over distance in ``n_sectors`` azimuth sectors within ``reach_m``), and a lamp above its
    sector's horizon sees the point. Columns rising less than ``clearance_m`` above the ray's start are the
    point's own surface and do not count for the horizon (the ray cast never ignores anything).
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
        solid: tuple[FloatArray, npt.NDArray[np.int32]] | None = None,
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
            solid: More triangles that block rays but that points are not snapped to (the faces of space seen
                only behind surfaces, :func:`app.world.space_carving.occluded_voxels`): vertices, triangles.
            viewpoint_m: Where the sensor stood, shape (3,) [m]: a point's surface faces it (a noisy point
                just under a surface snaps to the sheet's back; its normal is turned to the seen side).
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
        self.viewpoint_m = None if viewpoint_m is None else np.asarray(viewpoint_m, dtype=np.float64).reshape(3)
        self._surface = _ray_scene([(v, f)])
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 × area: area-weighted
        vn = np.zeros_like(v)
        for c in range(3):
            np.add.at(vn, f[:, c], fn)
        self._vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
        self.solid_vertices_m, self.solid_triangles = (
            (np.empty((0, 3)), np.empty((0, 3), np.int32)) if solid is None else solid
        )
        self._rays = _ray_scene([(v, f), (self.solid_vertices_m, self.solid_triangles)])
        self._origin, self._top_z = self._height_map()
        self._keys = np.empty(0, dtype=np.int64)
        self._starts = np.empty((0, 6))
        self._blockers = np.empty(0, dtype=np.int64)
        self._all_v = np.ascontiguousarray(np.vstack([v, self.solid_vertices_m]))
        self._all_f = np.ascontiguousarray(np.vstack([f, self.solid_triangles + v.shape[0]]).astype(np.int64))
        self._horizons = np.empty((0, self.n_sectors), dtype=np.float32)
        self._lock = threading.Lock()
        self.pairs_cast = 0
        self.pairs_total = 0

    @property
    def triangle_count(self) -> int:
        """Triangles of the mesh."""
        return int(self.triangles.shape[0])

    def _height_map(self) -> tuple[FloatArray, FloatArray]:
        """The highest mesh point per column (vertices and triangle centres, grown by one column)."""
        # Vertices suffice: no triangle spans more than a column here (TSDF voxels and carved voxels ≤ cell_m),
        # and the one-column growth covers what lies between them.
        pts = np.vstack([self.vertices_m, self.solid_vertices_m])
        lo = pts.min(axis=0) - 2 * self.cell_m
        ij = np.floor((pts[:, :2] - lo[:2]) / self.cell_m).astype(np.int64)
        nx, ny = ij.max(axis=0) + 3
        return lo, _grown_tops(ij, pts[:, 2].copy(), int(nx), int(ny))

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
        if self.viewpoint_m is not None:  # a fragment seen from behind (a noisy point under the sheet)
            to_eye = self.viewpoint_m - near
            to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
            n *= np.where(np.einsum("ij,ij->i", n, to_eye) < 0.0, -1.0, 1.0)[:, None]
        # Along the normal only: moving to the nearest point of a slightly rounded foot would pull a point
        # towards the wall by millimetres.
        out = p + np.einsum("ij,ij->i", near - p, n)[:, None] * n
        far = np.linalg.norm(near - p, axis=1) > self.snap_max_m
        out[far] = p[far]
        n[far] = (0.0, 0.0, 1.0)
        return np.hstack([out, n])

    def _table(
        self, points_m: FloatArray
    ) -> tuple[npt.NDArray[np.int64], FloatArray, npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """(rows, ray starts, horizons, last blockers) for the points, adding unseen points' rows (one snapshot)."""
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
                keys_all = np.concatenate([self._keys, new_keys])
                order = np.argsort(keys_all, kind="stable")
                self._keys = keys_all[order]
                self._starts = np.concatenate([self._starts, starts])[order]
                self._horizons = np.concatenate([self._horizons, hz])[order]
                self._blockers = np.concatenate([self._blockers, np.full(len(hz), -1, np.int64)])[order]
                idx = np.searchsorted(self._keys, keys)
            return idx, self._starts, self._horizons, self._blockers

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
        rows, starts, horizons, blockers = self._table(pts)
        out, back = _sky_pairs(lamps, starts, horizons, rows, self.n_sectors, self.reach_m)
        pair_m, pair_k = np.nonzero(~(out | back))
        self.pairs_total += out.size
        if pair_m.size:
            origin, seg = self._segments(starts[rows[pair_k]], lamps[pair_m])
            # Shadows move little between lamp poses: the triangle that last shadowed a point mostly does again.
            again = _hits_triangle(origin, seg, blockers[rows[pair_k]], self._all_v, self._all_f)
            rest = np.flatnonzero(~again)
            self.pairs_cast += rest.size
            free, tri = self._cast_segments(origin[rest], seg[rest])
            lit = np.zeros(pair_m.size, dtype=bool)
            lit[rest] = free
            out[pair_m, pair_k] = lit
            hit = rest[~free]
            blockers[rows[pair_k[hit]]] = tri[~free]
        return out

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
        """(free, the hit triangle's index in the joined mesh) per segment, by Embree."""
        rays = np.hstack([origin, seg]).astype(np.float32)
        hit = self._rays.cast_rays(o3d.core.Tensor(rays), nthreads=numba.get_num_threads())  # pyright: ignore[reportCallIssue]
        free = ~(hit["t_hit"].numpy() < 1.0)
        tri = hit["primitive_ids"].numpy().astype(np.int64)
        tri = np.where(hit["geometry_ids"].numpy() == 1, tri + self.triangles.shape[0], tri)
        return free, tri

    def _cast(self, starts: FloatArray, lamps_m: FloatArray) -> npt.NDArray[np.bool_]:
        """True where the segment from the start (K, 6) to the lamp meets nothing."""
        return self._cast_segments(*self._segments(starts, lamps_m))[0]


@numba.njit(cache=True, parallel=True)
def _hits_triangle(origin, seg, tri, v, f):  # pragma: no cover - compiled
    """Whether each segment origin + t·seg, 0 < t < 1, crosses triangle tri (Möller–Trumbore; −1: no triangle)."""
    out = np.zeros(origin.shape[0], dtype=np.bool_)
    for i in numba.prange(origin.shape[0]):
        t = tri[i]
        if t < 0:
            continue
        a, b, c = f[t, 0], f[t, 1], f[t, 2]
        e1x, e1y, e1z = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e2x, e2y, e2z = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        dx, dy, dz = seg[i, 0], seg[i, 1], seg[i, 2]
        px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
        det = e1x * px + e1y * py + e1z * pz
        if abs(det) < 1e-15:
            continue
        inv = 1.0 / det
        sx, sy, sz = origin[i, 0] - v[a, 0], origin[i, 1] - v[a, 1], origin[i, 2] - v[a, 2]
        uu = (sx * px + sy * py + sz * pz) * inv
        if uu < 0.0 or uu > 1.0:
            continue
        qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
        vv = (dx * qx + dy * qy + dz * qz) * inv
        if vv < 0.0 or uu + vv > 1.0:
            continue
        tt = (e2x * qx + e2y * qy + e2z * qz) * inv
        out[i] = 0.0 < tt < 1.0
    return out


def occluder_from_depth(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    *,
    voxel_m: float = 0.004,
    near_m: float = 1.6,
) -> MeshOccluder:
    """The mesh occluder of a scan with known camera poses: TSDF surface plus the space seen only behind it.

    Args:
        depth_images_m: One depth image per view, shape (H, W) [m], 0 where no return.
        K: Intrinsics, shape (3, 3) [px].
        Ts_world_camera: Optical-frame poses, shape (V, 4, 4).
        voxel_m: TSDF voxel edge [m].
        near_m: Surfaces are fused, and space carved, from the returns nearer than this (the work space) [m].
    """
    from app.world.space_carving import occluded_voxels, voxel_faces

    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    v, f = tsdf_mesh(depth_images_m, K, Ts, voxel_m=voxel_m, max_depth_m=near_m)
    near = []
    for depth, T in zip(depth_images_m, Ts, strict=True):
        vv, uu = np.nonzero((depth > 0) & (depth < near_m))
        z = depth[vv, uu].astype(np.float64)
        cam = np.stack([(uu - K[0, 2]) / K[0, 0] * z, (vv - K[1, 2]) / K[1, 1] * z, z], axis=1)
        near.append(cam @ T[:3, :3].T + T[:3, 3])
    pts = np.vstack(near)
    bounds = np.array([pts.min(axis=0) - 0.02, pts.max(axis=0) + 0.02])
    solid, origin, res = occluded_voxels(depth_images_m, K, Ts, bounds)
    # Solid under a seen surface only matters to rays that came up through that surface: dropped (the
    # space under the table is all "seen behind"; keeping it would triple the triangles for nothing).
    ij = np.floor((v[:, :2] - origin[:2]) / res).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < solid.shape[:2]), axis=1)
    top = np.full(solid.shape[:2], -np.inf)
    np.maximum.at(top, (ij[ok, 0], ij[ok, 1]), v[ok, 2])
    z = origin[2] + (np.arange(solid.shape[2]) + 0.5) * res
    solid &= ~(z[None, None, :] < top[:, :, None] - res)
    return MeshOccluder(v, f, solid=voxel_faces(solid, origin, res), viewpoint_m=Ts[:, :3, 3].mean(axis=0))
