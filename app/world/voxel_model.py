"""The world model: a dense occupancy grid built from a point cloud, with surface-offset queries."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.exceptions import CloudError, InputError
from app.world.voxel_raycast import first_occupied_batch

FloatArray = npt.NDArray[np.float64]

DEFAULT_MAX_VOXELS = 120_000_000
"""Largest dense grid built (120 M voxels = 120 MB of booleans); larger extents need ``bounds_m``."""


class VoxelModel:
    """Occupancy at a fixed resolution: which voxels hold cloud points, and where their points are.

    The grid is a dense boolean array over the cloud's bounding box (one byte per voxel), so a voxel
    look-up is one index and a ray is a compiled voxel walk. Occupied voxels also keep the centroid of
    their points, which makes surface queries finer than the voxel size.
    """

    def __init__(
        self,
        occupancy: npt.NDArray[np.bool_],
        origin_m: FloatArray,
        resolution_m: float,
        keys: npt.NDArray[np.int64],
        centroids_m: FloatArray,
        counts: npt.NDArray[np.int64],
    ) -> None:
        """Wrap a built grid; use :meth:`from_points` to build one.

        Args:
            occupancy: Shape (nx, ny, nz); voxel (i, j, k) spans origin + res·[i, i+1)×[j, j+1)×[k, k+1).
            origin_m: Minimum corner of voxel (0, 0, 0), shape (3,) [m].
            resolution_m: Voxel edge [m].
            keys: Sorted linear indices (i·ny + j)·nz + k of the occupied voxels, shape (V,).
            centroids_m: Mean of the points in each occupied voxel, shape (V, 3) [m].
            counts: Points in each occupied voxel, shape (V,).
        """
        self.occupancy = occupancy
        self.origin_m = np.asarray(origin_m, dtype=np.float64)
        self.resolution_m = float(resolution_m)
        self.keys = keys
        self.centroids_m = centroids_m
        self.counts = counts
        for a in (self.occupancy, self.origin_m, self.keys, self.centroids_m, self.counts):
            a.setflags(write=False)

    @classmethod
    def from_points(
        cls,
        points_m: npt.ArrayLike,
        *,
        resolution_m: float = 0.01,
        min_points_per_voxel: int = 1,
        bounds_m: npt.ArrayLike | None = None,
        max_voxels: int = DEFAULT_MAX_VOXELS,
    ) -> VoxelModel:
        """Build the occupancy grid of a cloud (world frame).

        Args:
            points_m: Shape (N, 3) [m]; non-finite rows are dropped.
            resolution_m: Voxel edge [m].
            min_points_per_voxel: Voxels with fewer points stay free (removes isolated noise).
            bounds_m: Optional crop box, shape (2, 3): [min, max] corners [m].
            max_voxels: Refuse grids larger than this.

        Raises:
            InputError: Bad resolution or bounds.
            CloudError: No finite point (inside the bounds), or the grid would exceed ``max_voxels``.
        """
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise InputError(f"voxel resolution must be > 0 m; got {resolution_m}")
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        if bounds_m is not None:
            b = np.asarray(bounds_m, dtype=np.float64)
            if b.shape != (2, 3) or np.any(b[1] <= b[0]):
                raise InputError(f"bounds must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with min < max; got {b}")
            p = p[np.all((p >= b[0]) & (p <= b[1]), axis=1)]
        if p.shape[0] == 0:
            raise CloudError("cannot build a world model: the cloud has no finite point (inside the bounds)")
        res = float(resolution_m)
        origin = np.floor(p.min(axis=0) / res) * res - res  # one free voxel of padding
        ijk = np.floor((p - origin) / res).astype(np.int64)
        shape = ijk.max(axis=0) + 2
        if int(np.prod(shape)) > max_voxels:
            ext = (shape * res).round(2).tolist()
            raise CloudError(
                f"the cloud spans {ext} m: {int(np.prod(shape))} voxels at {res} m exceed {max_voxels};"
                " crop it with bounds_m or use a coarser resolution"
            )
        lin = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
        keys, inverse, counts = np.unique(lin, return_inverse=True, return_counts=True)
        sums = np.zeros((keys.size, 3))
        np.add.at(sums, inverse, p)
        keep = counts >= max(int(min_points_per_voxel), 1)
        keys, counts, centroids = keys[keep], counts[keep], sums[keep] / counts[keep, None]
        if keys.size == 0:
            raise CloudError(f"no voxel holds ≥ {min_points_per_voxel} points: the world model would be empty")
        occ = np.zeros(int(np.prod(shape)), dtype=bool)
        occ[keys] = True
        return cls(occ.reshape(tuple(shape)), origin, res, keys, centroids, counts)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid size in voxels (nx, ny, nz)."""
        nx, ny, nz = self.occupancy.shape
        return int(nx), int(ny), int(nz)

    @property
    def occupied_count(self) -> int:
        """Number of occupied voxels."""
        return int(self.keys.size)

    def voxel_centers_m(self) -> FloatArray:
        """Centres of the occupied voxels, shape (V, 3) [m] (e.g. for a voxel view)."""
        _, ny, nz = self.shape
        ijk = np.stack([self.keys // (ny * nz), (self.keys // nz) % ny, self.keys % nz], axis=1)
        return self.origin_m + (ijk + 0.5) * self.resolution_m

    def is_occupied(self, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each point lies in an occupied voxel, shape (N,) (outside the grid: free)."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        ijk = np.floor((p - self.origin_m) / self.resolution_m).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=1)
        out = np.zeros(p.shape[0], dtype=bool)
        i = ijk[inside]
        out[inside] = self.occupancy[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def surface_offset_m(
        self,
        points_m: npt.ArrayLike,
        direction: npt.ArrayLike,
        *,
        max_range_m: float = 0.5,
        start_above_m: float = 0.0,
    ) -> FloatArray:
        """Distance along ``direction`` from each point to the first occupied voxel's surface [m].

        The march starts ``start_above_m`` before each point (so a surface up to that far above a point
        of the fitted plane is found too, as a negative offset) and ends ``max_range_m`` past it. The
        distance is that of the hit voxel's point centroid along ``direction``, which resolves the
        surface finer than the voxel size when ``direction`` is along the surface normal (along a slant
        the hit can come up to one voxel early: the voxel's face is met before its points). Typical
        use: points on the fitted plane, direction = −plane normal (down): the actual surface lies
        ``offset`` below each point.

        Args:
            points_m: Shape (N, 3) [m].
            direction: Shape (3,), normalised here.
            max_range_m: How far past each point to look [m].
            start_above_m: How far before each point to start [m].

        Returns:
            Shape (N,) [m]; NaN where no occupied voxel lies within the range.
        """
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(direction, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(d)
        if not norm > 0:
            raise InputError(f"direction must be a non-zero vector; got {d}")
        if not (max_range_m > 0 and start_above_m >= 0):
            raise InputError(f"need max_range_m > 0 and start_above_m ≥ 0; got {max_range_m}, {start_above_m}")
        d = d / norm
        starts = np.ascontiguousarray(p - start_above_m * d)
        t = first_occupied_batch(
            self.occupancy, self.origin_m, self.resolution_m, starts, d, start_above_m + max_range_m
        )
        out = np.full(p.shape[0], np.nan)
        hit = t >= 0
        if np.any(hit):
            q = starts[hit] + (t[hit] + 1e-9)[:, None] * d
            ijk = np.floor((q - self.origin_m) / self.resolution_m).astype(np.int64)
            ijk = np.clip(ijk, 0, np.array(self.shape) - 1)
            _, ny, nz = self.shape
            lin = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
            idx = np.clip(np.searchsorted(self.keys, lin), 0, self.keys.size - 1)
            found = self.keys[idx] == lin
            c = self.centroids_m[idx]
            entry = t[hit] - start_above_m
            out[hit] = np.where(found, np.einsum("nk,k->n", c - p[hit], d), entry)
        return out

    def top_z_m(self) -> FloatArray:
        """Height of the top face of each column's highest occupied voxel, shape (nx, ny) [m]; −inf if empty."""
        return column_tops_m(self.occupancy, self.origin_m, self.resolution_m)

    def boundary_mesh(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32], npt.NDArray[np.int64]]:
        """The faces between occupied and free voxels as triangles (for ray casting and a voxel view).

        Returns:
            (vertices (V, 3) [m], faces (F, 3), voxel key of each face's quad (F/2,)): two triangles per
            exposed voxel face; triangles q and q + F/2 make quad q.
        """
        occ = self.occupancy
        padded = np.pad(occ, 1)
        quads = []
        owners: list[npt.NDArray[np.int64]] = []
        unit = np.eye(3, dtype=np.int64)
        for a in range(3):
            b, c = [x for x in range(3) if x != a]
            for side in (-1, 1):
                sl = [slice(1, -1)] * 3
                sl[a] = slice(1 + side, padded.shape[a] - 1 + side)
                ijk = np.argwhere(occ & ~padded[tuple(sl)])
                owners.append((ijk[:, 0] * occ.shape[1] + ijk[:, 1]) * occ.shape[2] + ijk[:, 2])
                base = ijk + unit[a] * (side > 0)
                corners = [base, base + unit[b], base + unit[b] + unit[c], base + unit[c]]
                quads.append(np.stack(corners, axis=1))
        q = np.concatenate(quads)  # (Q, 4, 3) voxel-corner indices
        vertices = (self.origin_m + q.reshape(-1, 3) * self.resolution_m).astype(np.float32)
        first = 4 * np.arange(q.shape[0], dtype=np.uint32)[:, None]
        faces = np.concatenate([first + np.array([0, 1, 2]), first + np.array([0, 2, 3])]).astype(np.uint32)
        return vertices, faces, np.concatenate(owners).astype(np.int64)


def column_tops_m(occupancy: npt.NDArray[np.bool_], origin_m: FloatArray, resolution_m: float) -> FloatArray:
    """Height of the top face of each column's highest occupied voxel, shape (nx, ny) [m]; −inf if empty.

    The column tops :func:`app.world.voxel_raycast.segment_blocker` walks a grid by.
    """
    nz = occupancy.shape[2]
    any_occ = occupancy.any(axis=2)
    top_k = nz - 1 - np.argmax(occupancy[:, :, ::-1], axis=2)
    return np.where(any_occ, origin_m[2] + (top_k + 1) * resolution_m, -np.inf)
