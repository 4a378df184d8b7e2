"""Space no camera ray was seen to pass through: solid for the shadow test (never brighter than the truth).

A TSDF holds only the surfaces the camera saw; faces it saw at grazing incidence (a box's side, its top
from a head camera ~17 cm higher) give no return and leave holes a shadow ray slips through. The rule is
the conservative one of free-space carving: a voxel is free only where some view's ray passed through it
before that pixel's own measured return. Everything else inside a view's frustum — behind a return, or on
a ray that returned nothing (the unseen top of a box, a face at grazing incidence) — may be solid and
counts as solid. Outside every frustum nothing was observed either way; the carved box is the returns'
bounding box plus a margin, so that is only its corners beyond the image edges, and it counts as free
(see docs/world.md, "Mesh occluder", for what that costs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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
    max_voxels: int = 64_000_000,
) -> tuple[npt.NDArray[np.bool_], FloatArray, float]:
    """Voxels inside some view's frustum that no view saw in front of or on a return (solid).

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
    depths = np.ascontiguousarray(np.stack([np.asarray(d, dtype=np.float32) for d in depth_images_m]))
    # A voxel spans ~3 pixels at 1 m: next to a ray that returned nothing it is freed by no view's pixel (one
    # unreturned ray of its 3×3 neighbourhood keeps it), so the solid never falls short of the unseen space by
    # a voxel's rounding. (Not the nearest depth of the neighbourhood: that would stand a row of solid voxels
    # behind every silhouette, over table points beside an object that the camera saw.)
    from scipy.ndimage import minimum_filter

    seen = []
    for d in depths:
        f = free_depth_m(d, margin_m=margin_m)
        seen.append(np.where(minimum_filter(f, size=3, mode="nearest") > 0, f, 0.0).astype(np.float32))
    seen = np.ascontiguousarray(np.stack(seen))
    solid = _carve(seen, np.asarray(K, dtype=np.float64), Ts_cam_world, lo, res, int(dims[0]), int(dims[1]),
                   int(dims[2]), float(margin_m))  # fmt: skip
    return solid, lo, res


def free_depth_m(
    depth_m: npt.NDArray[np.float32], *, margin_m: float = 0.012, min_neighbours: int = 6
) -> npt.NDArray[np.float32]:
    """How far each pixel's ray is known to be free, less the carving's on-surface margin [m]; 0: nothing known.

    A pixel with a return: its return (the carving frees up to it plus ``margin_m``; the TSDF holds the
    surface there). A pixel without one — a face at grazing incidence, the far side of a depth edge, a
    dropout — saw no surface, though one is there somewhere along its ray. Only an isolated hole (at least
    ``min_neighbours`` of its 8 neighbours returned) is freed, and only up to the *nearest* of their returns,
    with no margin: an obstacle nearer than that would have to fit between rays that saw past it. Never the
    farthest or the median of the neighbours: at the rim of a region without returns (the unseen top or side
    of a box) the returns are often the floor behind, and would free the ray through the object. (Freeing
    thinner gaps — returns on both sides within 1–2 px — made the box's unseen side up to 0.06 too bright.)

    Args:
        depth_m: Shape (H, W) [m], 0 where no return.
        margin_m: The carving's on-surface margin [m] (subtracted where there is no return).
        min_neighbours: Returned neighbours that make a hole isolated.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    h, w = d.shape
    pad = np.pad(np.where(d > 0, d, np.inf), 1, constant_values=np.inf)
    nb = np.stack([pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)
                   if (di, dj) != (0, 0)])  # fmt: skip
    isolated = (d <= 0) & (np.sum(np.isfinite(nb), axis=0) >= min_neighbours)
    fill = nb.min(axis=0) - margin_m
    out = np.where(d > 0, d, np.where(isolated & (fill > 0), fill, 0.0))
    return np.ascontiguousarray(out.astype(np.float32))


@numba.njit(cache=True, parallel=True)
def _carve(seen, K, Ts_cam_world, lo, res, nx, ny, nz, margin_m):  # pragma: no cover - compiled
    """Per voxel: inside some view's frustum, and in front of or on a return in none (solid)."""
    n_views, h, w = seen.shape
    out = np.zeros((nx, ny, nz), dtype=np.bool_)
    for i in numba.prange(nx):
        x = lo[0] + (i + 0.5) * res
        for j in range(ny):
            y = lo[1] + (j + 0.5) * res
            for k in range(nz):
                z = lo[2] + (k + 0.5) * res
                observed = False
                free = False
                for c in range(n_views):
                    T = Ts_cam_world[c]
                    cz = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
                    if cz <= 0.0:
                        continue
                    cx = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
                    cy = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
                    u = math.floor(K[0, 0] * cx / cz + K[0, 2] + 0.5)
                    v = math.floor(K[1, 1] * cy / cz + K[1, 2] + 0.5)
                    if u < 0 or u >= w or v < 0 or v >= h:
                        continue
                    observed = True
                    if seen[c, v, u] > 0.0 and cz <= seen[c, v, u] + margin_m:
                        free = True  # in front of the pixel's return, or on it (the TSDF has that)
                        break
                out[i, j, k] = observed and not free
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


def solid_boxes(solid: npt.NDArray[np.bool_], origin_m: FloatArray, voxel_m: float) -> FloatArray:
    """The voxel set as disjoint axis-aligned boxes (greedy: runs along z, grown along y, then x), world frame.

    A handful of boxes stands for what were millions of voxel faces: fewer triangles to ray cast, and a
    remembered blocker (one box) that keeps blocking the next lamp poses of a shadowed point.

    Returns:
        Shape (B, 2, 3) [m]: each box's min and max corners.
    """
    ijk = _greedy_boxes(np.ascontiguousarray(solid))
    return np.asarray(origin_m, dtype=np.float64) + float(voxel_m) * ijk.reshape(-1, 2, 3).astype(np.float64)


@numba.njit(cache=True)
def _greedy_boxes(solid):  # noqa: PLR0912  # pragma: no cover - compiled
    """(B, 6) voxel index boxes [i0, j0, k0, i1, j1, k1) covering ``solid`` exactly, without overlaps."""
    nx, ny, nz = solid.shape
    used = np.zeros(solid.shape, dtype=np.bool_)
    out = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if not solid[i, j, k] or used[i, j, k]:
                    continue
                k1 = k + 1
                while k1 < nz and solid[i, j, k1] and not used[i, j, k1]:
                    k1 += 1
                j1 = j + 1
                while j1 < ny:
                    ok = True
                    for kk in range(k, k1):
                        if not solid[i, j1, kk] or used[i, j1, kk]:
                            ok = False
                            break
                    if not ok:
                        break
                    j1 += 1
                i1 = i + 1
                while i1 < nx:
                    ok = True
                    for jj in range(j, j1):
                        for kk in range(k, k1):
                            if not solid[i1, jj, kk] or used[i1, jj, kk]:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                    i1 += 1
                used[i:i1, j:j1, k:k1] = True
                out.append((i, j, k, i1, j1, k1))
    res = np.empty((len(out), 6), dtype=np.int64)
    for n in range(len(out)):
        for c in range(6):
            res[n, c] = out[n][c]
    return res
