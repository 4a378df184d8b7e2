"""Compiled kernels of the beam model: the only place where irradiance is computed.

One element function, :func:`irradiance_at`, states the physics (similarity scaling of the measured
profiles with axial distance, blending between profile heights, the incidence-cosine ratio); the
vectorised kernels around it are loops over it. numba compiles them once (cached on disk), which is
what lets the accumulator integrate tens of thousands of lamp samples per second over a 5 mm grid.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.compiled import numba

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def _profile(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, i: int, r: float, h: float) -> float:
    """Profile i scaled to axial distance h: E0(r·h0/h)·(h0/h)², linear look-up in the tabulated PCHIP."""
    scale = h0[i] / h
    x = r * scale * inv_dr[i]
    n = luts.shape[1] - 2
    if x >= n:
        return 0.0
    j = int(x)
    f = x - j
    return (luts[i, j] + f * (luts[i, j + 1] - luts[i, j])) * scale * scale


@numba.njit(cache=True, inline="always")
def perpendicular_at(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, r: float, h: float) -> float:
    """Irradiance on a plane perpendicular to the axis at radius r, axial distance h [W/m²]."""
    if h <= 0.0:
        return 0.0
    p = h0.shape[0]
    if p == 1 or h <= h0[0]:
        return _profile(luts, inv_dr, h0, 0, r, h)
    if h >= h0[p - 1]:
        return _profile(luts, inv_dr, h0, p - 1, r, h)
    hi = 1
    while h0[hi] < h:
        hi += 1
    w = (h - h0[hi - 1]) / (h0[hi] - h0[hi - 1])
    return (1.0 - w) * _profile(luts, inv_dr, h0, hi - 1, r, h) + w * _profile(luts, inv_dr, h0, hi, r, h)


@numba.njit(cache=True, inline="always")
def irradiance_at(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    p: FloatArray,
    a: FloatArray,
    x: FloatArray,
    n: FloatArray,
    use_normal: bool,
) -> float:
    """Irradiance from a lamp at p with unit axis a on a point x with unit outward normal n [W/m²].

    E = E⊥(r, h) · (−d·n)/(d·a): the measured perpendicular irradiance times the ratio of the cosines
    of incidence on the surface and on the perpendicular meter plane, both along the ray d = x − p.
    """
    return irradiance_xyz(
        luts, inv_dr, h0, p[0], p[1], p[2], a[0], a[1], a[2], x[0], x[1], x[2], n[0], n[1], n[2], use_normal
    )


@numba.njit(cache=True, inline="always")
def irradiance_xyz(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    px: float,
    py: float,
    pz: float,
    ax: float,
    ay: float,
    az: float,
    x: float,
    y: float,
    z: float,
    nx: float,
    ny: float,
    nz: float,
    use_normal: bool,
) -> float:
    """:func:`irradiance_at` on scalar coordinates (the form the inner loops call)."""
    dx = x - px
    dy = y - py
    dz = z - pz
    h = dx * ax + dy * ay + dz * az
    if h <= 0.0:
        return 0.0
    r = math.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0))
    e = perpendicular_at(luts, inv_dr, h0, r, h)
    if e == 0.0 or not use_normal:
        return e
    cos_n = -(dx * nx + dy * ny + dz * nz)
    if cos_n <= 0.0:
        return 0.0
    return e * cos_n / h


@numba.njit(cache=True)
def perpendicular_grid(
    luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, r: FloatArray, h: FloatArray
) -> FloatArray:
    """:func:`perpendicular_at` over flat arrays r, h (same length)."""
    out = np.empty(r.shape[0])
    for i in range(r.shape[0]):
        out[i] = perpendicular_at(luts, inv_dr, h0, r[i], h[i])
    return out


SERIAL_BELOW = 20_000
"""Problems with fewer (pose x point) pairs run on one thread: waking the thread pool costs more."""


@numba.njit(cache=True, fastmath=True)
def _matrix_columns(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    use_normal: bool,
    k_lo: int,
    k_hi: int,
    out: FloatArray,
) -> None:
    for k in range(k_lo, k_hi):
        for m in range(positions.shape[0]):
            out[m, k] = irradiance_at(luts, inv_dr, h0, positions[m], axes[m], points[k], normals[k], use_normal)


@numba.njit(cache=True, parallel=True)
def _matrix_parallel(luts, inv_dr, h0, positions, axes, points, normals, use_normal, out):
    k_count = points.shape[0]
    n_chunks = 64
    for c in numba.prange(n_chunks):
        lo, hi = c * k_count // n_chunks, (c + 1) * k_count // n_chunks
        _matrix_columns(luts, inv_dr, h0, positions, axes, points, normals, use_normal, lo, hi, out)


def irradiance_matrix(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    use_normal: bool,
) -> FloatArray:
    """:func:`irradiance_at` for every (lamp pose m, point k): shape (M, K)."""
    out = np.empty((positions.shape[0], points.shape[0]))
    if out.size < SERIAL_BELOW:
        _matrix_columns(luts, inv_dr, h0, positions, axes, points, normals, use_normal, 0, points.shape[0], out)
    else:
        _matrix_parallel(luts, inv_dr, h0, positions, axes, points, normals, use_normal, out)
    return out


@numba.njit(cache=True, fastmath=True)
def _accumulate_range(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    weights_s: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    candidates: npt.NDArray[np.intp],
    visible: npt.NDArray[np.bool_],
    dose: FloatArray,
    lo: int,
    hi: int,
) -> None:
    use_vis = visible.shape[0] > 0
    for kk in range(lo, hi):
        k = candidates[kk]
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        nx, ny, nz = normals[k, 0], normals[k, 1], normals[k, 2]
        s = 0.0
        for m in range(positions.shape[0]):
            if use_vis and not visible[m, kk]:
                continue
            p, a = positions[m], axes[m]
            e = irradiance_xyz(luts, inv_dr, h0, p[0], p[1], p[2], a[0], a[1], a[2], x, y, z, nx, ny, nz, True)
            s += weights_s[m] * e
        dose[k] += s


@numba.njit(cache=True, parallel=True)
def _accumulate_parallel(luts, inv_dr, h0, positions, axes, weights_s, points, normals, candidates, visible, dose):
    n = candidates.shape[0]
    n_chunks = 64
    for c in numba.prange(n_chunks):
        lo, hi = c * n // n_chunks, (c + 1) * n // n_chunks
        _accumulate_range(
            luts, inv_dr, h0, positions, axes, weights_s, points, normals, candidates, visible, dose, lo, hi
        )


def accumulate(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    weights_s: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    candidates: npt.NDArray[np.intp],
    visible: npt.NDArray[np.bool_],
    dose: FloatArray,
) -> None:
    """dose[c] += Σ_m w_m·E_m(points[c]) for each candidate c; ``visible`` (M, K) masks shadowed pairs.

    ``visible`` with zero rows means everything is visible. Candidates are distinct, so the threads
    never write the same cell.
    """
    args = (luts, inv_dr, h0, positions, axes, weights_s, points, normals, candidates, visible, dose)
    if positions.shape[0] * candidates.shape[0] < SERIAL_BELOW:
        _accumulate_range(*args, 0, candidates.shape[0])
    else:
        _accumulate_parallel(*args)


@numba.njit(cache=True)
def cone_candidates(
    centre: FloatArray, axis: FloatArray, tan_cone: float, spread_m: float, points: FloatArray
) -> npt.NDArray[np.intp]:
    """Indices of points that may lie inside the light cone of any lamp pose near ``centre``.

    Conservative: a point is kept when its distance from the axis through ``centre`` is within the cone's
    radius at its axial distance, widened by the poses' spread.
    """
    out = np.empty(points.shape[0], dtype=np.intp)
    count = 0
    for k in range(points.shape[0]):
        dx = points[k, 0] - centre[0]
        dy = points[k, 1] - centre[1]
        dz = points[k, 2] - centre[2]
        h = dx * axis[0] + dy * axis[1] + dz * axis[2]
        if h < -spread_m:
            continue
        reach = tan_cone * max(h, 0.0) + spread_m * (1.0 + tan_cone) + 1e-9
        if dx * dx + dy * dy + dz * dz - h * h <= reach * reach:
            out[count] = k
            count += 1
    return out[:count]
