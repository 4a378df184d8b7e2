"""Compiled ray kernels over a dense occupancy grid: voxel traversal (Amanatides & Woo 1987) and shadow tests."""

# Compiled kernels take scalars positionally and branch per axis; numba needs int(math.floor(...)).
# ruff: noqa: PLR0912, PLR0915, RUF046, PLR1730

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.compiled import numba

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def _slab_clip(o, d, origin, dims, res, lo, hi):
    """Clip the ray parameter interval [lo, hi] of o + t·d to the grid's box (slab method); lo > hi: a miss."""
    for a in range(len(o)):
        b0 = origin[a]
        b1 = origin[a] + dims[a] * res
        if abs(d[a]) < 1e-12:
            if o[a] < b0 or o[a] >= b1:
                return 1.0, 0.0
        else:
            ta = (b0 - o[a]) / d[a]
            tb = (b1 - o[a]) / d[a]
            if ta > tb:
                ta, tb = tb, ta
            lo = max(lo, ta)
            hi = min(hi, tb)
    return lo, hi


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
    lo, hi = _slab_clip(o, d, origin, n, res, t0, t1)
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
def segment_blocker(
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
) -> int:
    """First occupied voxel (linear index (i·ny + j)·nz + k) on the segment o + t·d, t in [t0, t1]; −1 if none.

    d is a unit vector.
    Walks the grid's columns (2D Amanatides & Woo) instead of its voxels: in each column the segment
    spans a z interval, and only when that interval dips below the column's highest occupied voxel
    (``top_z``) are the voxels of the interval looked up. Same voxels as a 3D walk, far fewer steps.
    """
    nx, ny, nz = occ.shape
    o = (ox, oy)
    d = (dx, dy)
    lo, hi = _slab_clip(o, d, origin, (nx, ny), res, t0, t1)
    if lo > hi:
        return -1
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
                    return (i * ny + j) * nz + k
        if t_max[a] > hi:
            return -1
        t = t_max[a]
        t_max[a] += t_delta[a]
        idx[a] += step[a]
        if idx[a] < 0 or idx[a] >= (nx if a == 0 else ny):
            return -1
    return -1


@numba.njit(cache=True)
def segment_hits_voxel(
    origin: FloatArray,
    res: float,
    ny: int,
    nz: int,
    key: int,
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz: float,
    t0: float,
    t1: float,
) -> bool:
    """Whether the segment o + t·d, t in [t0, t1], passes through voxel ``key`` (slab test)."""
    i = key // (ny * nz)
    j = (key // nz) % ny
    k = key % nz
    lo = t0
    hi = t1
    for a, (o, d, c) in enumerate(((ox, dx, i), (oy, dy, j), (oz, dz, k))):
        b0 = origin[a] + c * res
        b1 = b0 + res
        if abs(d) < 1e-12:
            if o < b0 or o > b1:
                return False
        else:
            ta = (b0 - o) / d
            tb = (b1 - o) / d
            if ta > tb:
                ta, tb = tb, ta
            lo = max(lo, ta)
            hi = min(hi, tb)
            if lo > hi:
                return False
    return lo <= hi


@numba.njit(cache=True, parallel=True)
def first_occupied_batch(
    occ: npt.NDArray[np.bool_], origin: FloatArray, res: float, starts: FloatArray, d: FloatArray, t1: float
) -> FloatArray:
    """:func:`first_occupied_t` from each start along one unit direction d, t in [0, t1]; −1 where none."""
    out = np.empty(starts.shape[0])
    for k in numba.prange(starts.shape[0]):
        out[k] = first_occupied_t(occ, origin, res, starts[k, 0], starts[k, 1], starts[k, 2], d[0], d[1], d[2], 0.0, t1)
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def point_horizons(
    top_z: FloatArray,
    origin: FloatArray,
    res: float,
    points: FloatArray,
    n_sectors: int,
    reach_m: float,
    clearance_m: float,
    position_tolerance_m: float,
) -> npt.NDArray[np.float32]:
    """Horizon of each point in ``n_sectors`` azimuth sectors: max over obstacle columns of rise / distance.

    For point p and every grid column c within ``reach_m`` whose highest occupied voxel top T(c) is more
    than ``clearance_m`` above p: val = (T − z_p) / d, d the least horizontal distance from p to the
    column's square (less ``position_tolerance_m``, so the horizon also holds for any point that close),
    entered into every sector the square spans as seen from p. A lamp in sector s at elevation tan
    t > horizon[s] (and within the reach) sees p: every part of the segment that has risen the
    clearance passes above every column it crosses. inf in all sectors where a column is over p.
    """
    nx, ny = top_z.shape
    width = 2.0 * math.pi / n_sectors
    reach_cells = int(math.ceil(reach_m / res)) + 1
    out = np.zeros((points.shape[0], n_sectors), dtype=np.float32)
    for k in numba.prange(points.shape[0]):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        ci = int(math.floor((px - origin[0]) / res))
        cj = int(math.floor((py - origin[1]) / res))
        covered = False
        for i in range(max(ci - reach_cells, 0), min(ci + reach_cells + 1, nx)):
            if covered:
                break
            x0 = origin[0] + i * res - px
            x1 = x0 + res
            gx = max(x0, -x1, 0.0)
            for j in range(max(cj - reach_cells, 0), min(cj + reach_cells + 1, ny)):
                rise = top_z[i, j] - pz
                if rise <= clearance_m:
                    continue
                y0 = origin[1] + j * res - py
                y1 = y0 + res
                gy = max(y0, -y1, 0.0)
                d_min = math.sqrt(gx * gx + gy * gy) - position_tolerance_m
                if d_min > reach_m:
                    continue
                if d_min <= 1e-9:
                    covered = True
                    break
                val = rise / d_min * (1.0 + 1e-6)  # float32 storage must not round it down
                a_c = math.atan2(y0 + 0.5 * res, x0 + 0.5 * res)
                lo = 0.0
                hi = 0.0
                for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
                    diff = math.atan2(cy, cx) - a_c
                    if diff > math.pi:
                        diff -= 2.0 * math.pi
                    elif diff < -math.pi:
                        diff += 2.0 * math.pi
                    lo = min(lo, diff)
                    hi = max(hi, diff)
                s0 = int(math.floor((a_c + lo + math.pi) / width))
                s1 = int(math.floor((a_c + hi + math.pi) / width))
                for s in range(s0, s1 + 1):
                    q = s % n_sectors
                    if val > out[k, q]:
                        out[k, q] = val
        if covered:
            for q in range(n_sectors):
                out[k, q] = np.inf
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def visible_pairs(
    occ: npt.NDArray[np.bool_],
    top_z: FloatArray,
    origin: FloatArray,
    res: float,
    lamps: FloatArray,
    points: FloatArray,
    horizons: npt.NDArray[np.float32],
    rows: npt.NDArray[np.int64],
    reach_m: float,
    clearance_m: float,
    defer_walks: bool,
    blockers: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Shadow test of every (lamp m, point k): True where the segment is free of occupied voxels (+z up).

    Fast accept: the lamp is within ``reach_m`` horizontally, more than 19.5° up (cos > 1/3 from +z)
    and above point k's horizon in its azimuth sector (row ``rows[k]`` of the :func:`point_horizons`
    table; pass zero sectors to walk every pair). It is tested first for the ball around all lamp poses
    of the call (its lowest, farthest point against the worst sector it spans), then pose by pose.
    Otherwise the segment is walked, starting where it has risen ``clearance_m`` above the point (so a
    surface does not shadow itself), at most 3·clearance_m along the ray — or, with ``defer_walks``,
    only marked in the second output for a batched ray caster (:func:`walk_rays`).

    ``blockers`` (one per horizon row, −1 = none; pass an empty array to disable) remembers the voxel
    that last shadowed each point: shadows move little between lamp poses, so a pair whose segment
    passes through that (occupied) voxel is blocked without a walk — a slab test against one cube.

    Returns:
        (visible (M, K), to_walk (M, K)); to_walk is all False unless walks are deferred.
    """
    _, ny_g, nz_g = occ.shape
    use_blockers = blockers.shape[0] > 0
    m_count, k_count = lamps.shape[0], points.shape[0]
    n_sectors = horizons.shape[1]
    width = 2.0 * math.pi / max(n_sectors, 1)
    # The lamp poses of one call are usually a few sub-steps a few mm apart: one test for all of them
    # (against the ball around their centre) settles most points at once.
    cx, cy, cz = 0.0, 0.0, 0.0
    for m in range(m_count):
        cx += lamps[m, 0] / m_count
        cy += lamps[m, 1] / m_count
        cz += lamps[m, 2] / m_count
    ball = 0.0
    for m in range(m_count):
        ball = max(ball, math.sqrt((lamps[m, 0] - cx) ** 2 + (lamps[m, 1] - cy) ** 2 + (lamps[m, 2] - cz) ** 2))
    # Stored point-major (each point's poses side by side), returned transposed as (M, K) views.
    out = np.empty((k_count, m_count), dtype=np.bool_)
    walk = np.zeros((k_count, m_count), dtype=np.bool_)
    for k in numba.prange(k_count):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        row = rows[k] if n_sectors > 0 else 0
        if n_sectors > 0:
            hd_c = math.sqrt((cx - px) ** 2 + (cy - py) ** 2)
            e_lo = cz - pz - ball
            hd_hi = hd_c + ball
            if e_lo * 2.8284271247461903 > hd_hi and hd_hi <= reach_m:
                if hd_c > ball:
                    phi = math.atan2(cy - py, cx - px) + math.pi
                    delta = math.asin(ball / hd_c)
                    s0 = int(math.floor((phi - delta) / width))
                    s1 = int(math.floor((phi + delta) / width))
                else:
                    s0, s1 = 0, n_sectors - 1
                worst = 0.0
                for s in range(s0, s1 + 1):
                    worst = max(worst, horizons[row, s % n_sectors])
                if e_lo > hd_hi * worst:
                    for m in range(m_count):
                        out[k, m] = True
                    continue
        for m in range(m_count):
            dx, dy, e = lamps[m, 0] - px, lamps[m, 1] - py, lamps[m, 2] - pz
            hd = math.sqrt(dx * dx + dy * dy)
            length = math.sqrt(hd * hd + e * e)
            # Only above 19.5° elevation, where the walk also skips exactly the clearance rise.
            if n_sectors > 0 and e * 2.8284271247461903 > hd and 1e-9 < hd <= reach_m:
                s = int((math.atan2(dy, dx) + math.pi) / width) % n_sectors
                if e > hd * horizons[row, s]:
                    out[k, m] = True
                    continue
            if length < 1e-12:
                out[k, m] = True
                continue
            cos_up = e / length
            t0 = 3.0 * clearance_m
            if cos_up > 1.0 / 3.0:
                t0 = clearance_m / cos_up
            if t0 >= length:
                out[k, m] = True
                continue
            ux, uy, uz = dx / length, dy / length, e / length
            if use_blockers and blockers[row] >= 0:
                if segment_hits_voxel(origin, res, ny_g, nz_g, blockers[row], px, py, pz, ux, uy, uz, t0, length):
                    out[k, m] = False
                    continue
            if defer_walks:
                out[k, m] = False
                walk[k, m] = True
                continue
            hit = segment_blocker(occ, top_z, origin, res, px, py, pz, ux, uy, uz, t0, length)
            out[k, m] = hit < 0
            if use_blockers and hit >= 0:
                blockers[row] = hit
    return out.T, walk.T


@numba.njit(cache=True)
def walk_rays(
    lamps: FloatArray,
    points: FloatArray,
    pair_m: npt.NDArray[np.int64],
    pair_k: npt.NDArray[np.int64],
    clearance_m: float,
) -> npt.NDArray[np.float32]:
    """Rays (origin, direction) for Open3D's ``test_occlusions`` with tnear = 0, tfar = 1.

    Each is the part of the segment from point k to lamp m that :func:`visible_pairs` would walk.
    """
    out = np.empty((pair_m.shape[0], 6), dtype=np.float32)
    for w in range(pair_m.shape[0]):
        m, k = pair_m[w], pair_k[w]
        dx, dy, dz = lamps[m, 0] - points[k, 0], lamps[m, 1] - points[k, 1], lamps[m, 2] - points[k, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        cos_up = dz / length
        t0 = 3.0 * clearance_m
        if cos_up > 1.0 / 3.0:
            t0 = clearance_m / cos_up
        f = t0 / length
        out[w, 0] = points[k, 0] + f * dx
        out[w, 1] = points[k, 1] + f * dy
        out[w, 2] = points[k, 2] + f * dz
        out[w, 3] = (1.0 - f) * dx
        out[w, 4] = (1.0 - f) * dy
        out[w, 5] = (1.0 - f) * dz
    return out
