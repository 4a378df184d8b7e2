"""Space the depth frames saw behind a surface and never saw free: solid for the shadow test.

A TSDF holds only the surfaces the camera saw; faces it saw at grazing incidence (a box's side, its top
from a head camera ~17 cm higher) give no return and leave holes a shadow ray slips through. A voxel that
some view saw *behind* a measured surface (occluded) and no view saw *in front of* one (free) may be
solid, and counts as solid: never brighter than the truth.
"""

from __future__ import annotations

from collections.abc import Sequence

import math

import numpy as np
import numpy.typing as npt

from app.compiled import numba
from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


def occluded_voxels(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    bounds_m: FloatArray,
    *,
    voxel_m: float = 0.005,
    margin_m: float = 0.012,
    max_voxels: int = 30_000_000,
) -> tuple[npt.NDArray[np.bool_], FloatArray, float]:
    """Voxels seen behind a measured surface by some view and in front of or on one by none.

    Args:
        depth_images_m: One depth image per view, shape (H, W) [m], 0 where no return.
        K: Intrinsics, shape (3, 3) [px].
        Ts_world_camera: Optical-frame poses, shape (V, 4, 4).
        bounds_m: The box carved, shape (2, 3) [m] (min, max corners).
        voxel_m: Voxel edge [m]; coarsened so that the grid holds at most ``max_voxels``.
        margin_m: Along a view ray, voxels within this of the measured depth are on the surface (not solid) [m].
        max_voxels: Largest grid built.

    Returns:
        (solid (nx, ny, nz), origin (3,) [m], voxel edge [m]).
    """
    lo, hi = np.asarray(bounds_m, dtype=np.float64).reshape(2, 3)
    if not np.all(hi > lo):
        raise InputError(f"carving bounds must have max > min; got {lo.tolist()}, {hi.tolist()}")
    res = float(voxel_m)
    while np.prod(np.ceil((hi - lo) / res)) > max_voxels:
        res *= 1.25
    dims = np.ceil((hi - lo) / res).astype(np.int64)
    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    Ts_cam_world = np.ascontiguousarray(np.linalg.inv(Ts))
    from scipy.ndimage import maximum_filter

    depths = np.ascontiguousarray(np.stack([np.asarray(d, dtype=np.float32) for d in depth_images_m]))
    # Freed by the farthest return of a pixel's 3×3 neighbourhood: a voxel at a silhouette (or over a pixel
    # the sensor dropped) is not kept solid by one pixel's rounding.
    far = np.ascontiguousarray(np.stack([maximum_filter(d, size=3, mode="nearest") for d in depths]))
    solid = _carve(depths, far, np.asarray(K, dtype=np.float64), Ts_cam_world, lo, res, int(dims[0]), int(dims[1]),
                   int(dims[2]), float(margin_m))  # fmt: skip
    return solid, lo, res


@numba.njit(cache=True, parallel=True)
def _carve(depths, far, K, Ts_cam_world, lo, res, nx, ny, nz, margin_m):  # pragma: no cover - compiled
    """Per voxel: behind a measured surface in some view, and in front of or on one in none."""
    n_views, h, w = depths.shape
    out = np.zeros((nx, ny, nz), dtype=np.bool_)
    for i in numba.prange(nx):
        x = lo[0] + (i + 0.5) * res
        for j in range(ny):
            y = lo[1] + (j + 0.5) * res
            for k in range(nz):
                z = lo[2] + (k + 0.5) * res
                behind = False
                free = False
                for c in range(n_views):
                    T = Ts_cam_world[c]
                    cz = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
                    if cz <= 0.0:
                        continue
                    cx = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
                    cy = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
                    u = int(math.floor(K[0, 0] * cx / cz + K[0, 2] + 0.5))
                    v = int(math.floor(K[1, 1] * cy / cz + K[1, 2] + 0.5))
                    if u < 0 or u >= w or v < 0 or v >= h:
                        continue
                    if far[c, v, u] > 0.0 and cz <= far[c, v, u] + margin_m:
                        free = True  # in front of a measured surface, or on it (the TSDF has that)
                        break
                    if depths[c, v, u] > 0.0:
                        behind = True
                out[i, j, k] = behind and not free
    return out


def voxel_faces(
    solid: npt.NDArray[np.bool_], origin_m: FloatArray, voxel_m: float
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """The boundary faces of a voxel set as triangles (two per exposed face), world frame.

    Returns:
        Vertices (P, 3) [m] and triangles (F, 3).
    """
    pad = np.pad(solid, 1)
    verts, tris = [], []
    n = 0
    for axis in range(3):
        for step in (-1, 1):
            nb = np.roll(pad, -step, axis=axis)
            face = (pad & ~nb)[1:-1, 1:-1, 1:-1]
            idx = np.argwhere(face).astype(np.float64)
            if idx.size == 0:
                continue
            base = idx.copy()
            if step == 1:
                base[:, axis] += 1.0
            a, b = [ax for ax in range(3) if ax != axis]
            quad = np.repeat(base[:, None, :], 4, axis=1)
            quad[:, 1, a] += 1.0
            quad[:, 2, a] += 1.0
            quad[:, 2, b] += 1.0
            quad[:, 3, b] += 1.0
            verts.append(origin_m + voxel_m * quad.reshape(-1, 3))
            k = n + 4 * np.arange(idx.shape[0])[:, None]
            tris.append(np.vstack([np.hstack([k, k + 1, k + 2]), np.hstack([k, k + 2, k + 3])]))
            n += 4 * idx.shape[0]
    if not verts:
        return np.empty((0, 3)), np.empty((0, 3), dtype=np.int32)
    return np.vstack(verts), np.vstack(tris).astype(np.int32)
