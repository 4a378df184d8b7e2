"""Compiled ray kernels over a dense occupancy grid: voxel traversal (Amanatides & Woo 1987) and shadow tests."""

# Compiled kernels take scalars positionally and branch per axis; numba needs int(math.floor(...)).
# ruff: noqa: PLR0912, PLR0915, PLR0917, RUF046, PLR1730

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# As in app/dose/beam_kernel.py: OpenMP first (thread-safe, always there); an old TBB only warns.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


@numba.njit(cache=True)
def first_occupied_t(
    occ: npt.NDArray[np.bool_],
    origin: FloatArray,
    res: float,
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz: float,
    t0: float,
    t1: float,
) -> float:
    """Ray parameter where the ray o + t·d (d unit) first enters an occupied voxel in [t0, t1]; −1 if none.

    The grid's voxel (i, j, k) spans origin + res·[i, i+1) × [j, j+1) × [k, k+1); outside the grid is free.
    """
    n = occ.shape
    o = (ox, oy, oz)
    d = (dx, dy, dz)
    lo = t0
    hi = t1
    for a in range(3):  # clip [t0, t1] to the grid's box (slab method)
        b0 = origin[a]
        b1 = origin[a] + n[a] * res
        if abs(d[a]) < 1e-12:
            if o[a] < b0 or o[a] >= b1:
                return -1.0
        else:
            ta = (b0 - o[a]) / d[a]
            tb = (b1 - o[a]) / d[a]
            if ta > tb:
                ta, tb = tb, ta
            lo = max(lo, ta)
            hi = min(hi, tb)
    if lo > hi:
        return -1.0
    idx = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    t_max = np.empty(3)
    t_delta = np.empty(3)
    for a in range(3):
        q = (o[a] + lo * d[a] - origin[a]) / res
        i = int(math.floor(q))
        idx[a] = min(max(i, 0), n[a] - 1)
        if d[a] > 1e-12:
            step[a] = 1
            t_max[a] = (origin[a] + (idx[a] + 1) * res - o[a]) / d[a]
            t_delta[a] = res / d[a]
        elif d[a] < -1e-12:
            step[a] = -1
            t_max[a] = (origin[a] + idx[a] * res - o[a]) / d[a]
            t_delta[a] = -res / d[a]
        else:
            step[a] = 0
            t_max[a] = np.inf
            t_delta[a] = np.inf
    t = lo
    while t <= hi:
        if occ[idx[0], idx[1], idx[2]]:
            return t
        a = 0
        if t_max[1] < t_max[a]:
            a = 1
        if t_max[2] < t_max[a]:
            a = 2
        t = t_max[a]
        t_max[a] += t_delta[a]
        idx[a] += step[a]
        if idx[a] < 0 or idx[a] >= n[a]:
            return -1.0
    return -1.0


@numba.njit(cache=True)
def segment_blocked(
    occ: npt.NDArray[np.bool_],
    top_z: FloatArray,
    origin: FloatArray,
    res: float,
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz: float,
    t0: float,
    t1: float,
) -> bool:
    """Whether the segment o + t·d, t in [t0, t1] (d unit), passes through an occupied voxel.

    Walks the grid's columns (2D Amanatides & Woo) instead of its voxels: in each column the segment
    spans a z interval, and only when that interval dips below the column's highest occupied voxel
    (``top_z``) are the voxels of the interval looked up. Same voxels as a 3D walk, far fewer steps.
    """
    nx, ny, nz = occ.shape
    o = (ox, oy)
    d = (dx, dy)
    lo = t0
    hi = t1
    for a in range(2):
        b0 = origin[a]
        b1 = origin[a] + (nx if a == 0 else ny) * res
        if abs(d[a]) < 1e-12:
            if o[a] < b0 or o[a] >= b1:
                return False
        else:
            ta = (b0 - o[a]) / d[a]
            tb = (b1 - o[a]) / d[a]
            if ta > tb:
                ta, tb = tb, ta
            lo = max(lo, ta)
            hi = min(hi, tb)
    if lo > hi:
        return False
    idx = np.empty(2, np.int64)
    step = np.empty(2, np.int64)
    t_max = np.empty(2)
    t_delta = np.empty(2)
    for a in range(2):
        q = (o[a] + lo * d[a] - origin[a]) / res
        idx[a] = min(max(int(math.floor(q)), 0), (nx if a == 0 else ny) - 1)
        if d[a] > 1e-12:
            step[a] = 1
            t_max[a] = (origin[a] + (idx[a] + 1) * res - o[a]) / d[a]
            t_delta[a] = res / d[a]
        elif d[a] < -1e-12:
            step[a] = -1
            t_max[a] = (origin[a] + idx[a] * res - o[a]) / d[a]
            t_delta[a] = -res / d[a]
        else:
            step[a] = 0
            t_max[a] = np.inf
            t_delta[a] = np.inf
    t = lo
    while t <= hi:
        a = 0 if t_max[0] <= t_max[1] else 1
        t_out = min(t_max[a], hi)
        i, j = idx[0], idx[1]
        top = top_z[i, j]
        za = oz + t * dz
        zb = oz + t_out * dz
        z_lo = min(za, zb)
        if z_lo < top:
            z_hi = min(max(za, zb), top)
            k0 = max(int(math.floor((z_lo - origin[2]) / res)), 0)
            k1 = min(int(math.floor((z_hi - origin[2]) / res)), nz - 1)
            for k in range(k0, k1 + 1):
                if occ[i, j, k]:
                    return True
        if t_max[a] > hi:
            return False
        t = t_max[a]
        t_max[a] += t_delta[a]
        idx[a] += step[a]
        if idx[a] < 0 or idx[a] >= (nx if a == 0 else ny):
            return False
    return False


@numba.njit(cache=True, parallel=True)
def first_occupied_batch(
    occ: npt.NDArray[np.bool_], origin: FloatArray, res: float, starts: FloatArray, d: FloatArray, t1: float
) -> FloatArray:
    """:func:`first_occupied_t` from each start along one unit direction d, t in [0, t1]; −1 where none."""
    out = np.empty(starts.shape[0])
    for k in numba.prange(starts.shape[0]):
        out[k] = first_occupied_t(occ, origin, res, starts[k, 0], starts[k, 1], starts[k, 2], d[0], d[1], d[2], 0.0, t1)
    return out


@numba.njit(cache=True, parallel=True)
def clear_cone_heights(
    top_z: FloatArray,
    res: float,
    cols: npt.NDArray[np.int64],
    inv_tan: FloatArray,
    reach_cells: int,
    clearance_m: float,
) -> FloatArray:
    """For each listed column and cone level l: max over columns c' in reach of top(c') − max(c, d'·cot θ_l).

    d' = max(0, distance between column centres − √2·res) is the least horizontal distance between any
    points of the two columns, and c the self-clearance. A point at height z in the column is clear at
    level l when the value is ≤ z: every segment from it that leaves within θ_l of up (and stays within
    the reach horizontally) passes above every occupied voxel once it has risen c. Shape (len(cols), L).
    """
    nx, ny = top_z.shape
    out = np.empty((cols.shape[0], inv_tan.shape[0]))
    r2 = reach_cells * reach_cells
    for q in numba.prange(cols.shape[0]):
        cx, cy = cols[q, 0], cols[q, 1]
        best = np.full(inv_tan.shape[0], -np.inf)
        for i in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
            for j in range(max(cy - reach_cells, 0), min(cy + reach_cells + 1, ny)):
                h = top_z[i, j]
                if h == -np.inf:
                    continue
                di, dj = i - cx, j - cy
                if di * di + dj * dj > r2:
                    continue
                dist = max(math.sqrt(di * di + dj * dj) * res - math.sqrt(2.0) * res, 0.0)
                for lv in range(inv_tan.shape[0]):
                    v = h - max(clearance_m, dist * inv_tan[lv])
                    if v > best[lv]:
                        best[lv] = v
        for lv in range(inv_tan.shape[0]):
            out[q, lv] = best[lv]
    return out


@numba.njit(cache=True, parallel=True)
def visible_pairs(
    occ: npt.NDArray[np.bool_],
    top_z: FloatArray,
    origin: FloatArray,
    res: float,
    lamps: FloatArray,
    points: FloatArray,
    clear_tan: FloatArray,
    reach_m: float,
    up: FloatArray,
    clearance_m: float,
) -> npt.NDArray[np.bool_]:
    """Shadow test of every (lamp m, point k): True where the segment is free of occupied voxels.

    Fast accept: the lamp lies inside point k's empty upward cone (tan of half-angle ``clear_tan[k]``,
    −1 when there is none, horizontal reach ``reach_m``). Otherwise the segment is traversed voxel by
    voxel, starting where it has risen ``clearance_m`` above the point (so a surface does not shadow
    itself), at most 3·clearance_m along the ray.
    """
    m_count, k_count = lamps.shape[0], points.shape[0]
    out = np.empty((m_count, k_count), dtype=np.bool_)
    for k in numba.prange(k_count):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        for m in range(m_count):
            dx, dy, dz = lamps[m, 0] - px, lamps[m, 1] - py, lamps[m, 2] - pz
            e = dx * up[0] + dy * up[1] + dz * up[2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            hd = math.sqrt(max(length * length - e * e, 0.0))
            if e > 0.0 and hd <= reach_m and hd <= e * clear_tan[k]:
                out[m, k] = True
                continue
            if length < 1e-12:
                out[m, k] = True
                continue
            cos_up = e / length
            t0 = 3.0 * clearance_m
            if cos_up > 1.0 / 3.0:
                t0 = clearance_m / cos_up
            if t0 >= length:
                out[m, k] = True
                continue
            ux, uy, uz = dx / length, dy / length, dz / length
            out[m, k] = not segment_blocked(occ, top_z, origin, res, px, py, pz, ux, uy, uz, t0, length)
    return out
