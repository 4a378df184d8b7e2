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
def _scaled(luts: FloatArray, i: int, inv_dr_i: float, h0_i: float, last: float, r: float, inv_h: float) -> float:
    """Profile i scaled to axial distance h = 1/inv_h: E0(r·h0/h)·(h0/h)², linear look-up in the tabulated PCHIP.

    ``last`` is the table index of the last measured radius; beyond it the profile is zero.
    """
    scale = h0_i * inv_h
    x = r * scale * inv_dr_i
    if x > last:
        return 0.0
    j = int(x)
    f = x - j
    return (luts[i, j] + f * (luts[i, j + 1] - luts[i, j])) * scale * scale


@numba.njit(cache=True, inline="always")
def _last_index(luts: FloatArray) -> int:
    """Index of a table's last measured value: the lamp's tables end with two zeros (``Lamp.beam_tables``)."""
    return luts.shape[1] - 3


@numba.njit(cache=True, inline="always")
def _profile(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, i: int, r: float, inv_h: float) -> float:
    """:func:`_scaled` for profile i of the tables."""
    return _scaled(luts, i, inv_dr[i], h0[i], _last_index(luts), r, inv_h)


@numba.njit(cache=True, inline="always")
def perpendicular_at(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, r: float, h: float) -> float:
    """Irradiance on a plane perpendicular to the axis at radius r, axial distance h [W/m²]."""
    if h <= 0.0:
        return 0.0
    return _perpendicular(luts, inv_dr, h0, r, h, 1.0 / h)


@numba.njit(cache=True, inline="always")
def _perpendicular(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray, r: float, h: float, inv_h: float) -> float:
    """:func:`perpendicular_at` for h > 0 given with its inverse (the inner loops have it already)."""
    p = h0.shape[0]
    if p == 1 or h <= h0[0]:
        return _profile(luts, inv_dr, h0, 0, r, inv_h)
    if h >= h0[p - 1]:
        return _profile(luts, inv_dr, h0, p - 1, r, inv_h)
    hi = 1
    while h0[hi] < h:
        hi += 1
    w = (h - h0[hi - 1]) / (h0[hi] - h0[hi - 1])
    return (1.0 - w) * _profile(luts, inv_dr, h0, hi - 1, r, inv_h) + w * _profile(luts, inv_dr, h0, hi, r, inv_h)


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
    inv_h = 1.0 / h
    r = math.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0))
    cos_n = -(dx * nx + dy * ny + dz * nz) if use_normal else h
    return _incident(luts, inv_dr, h0, h0.shape[0] == 1, inv_dr[0], h0[0], _last_index(luts), r, h, inv_h, cos_n)


@numba.njit(cache=True, inline="always")
def _incident(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    single: bool,
    inv_dr_0: float,
    h0_0: float,
    last: float,
    r: float,
    h: float,
    inv_h: float,
    cos_n: float,
) -> float:
    """E = E⊥(r, h)·cos_n/h for a ray at radius r, axial distance h > 0, with cos_n = −d·n (|d| cos θ_n).

    ``single`` (one profile) with its ``inv_dr_0``, ``h0_0`` and the table's ``last`` index are passed in
    so that the loops can hoist them: the single-profile look-up then runs twice as fast.
    """
    out = 0.0
    if cos_n > 0.0:
        if single:
            e = _scaled(luts, 0, inv_dr_0, h0_0, last, r, inv_h)
        else:
            e = _perpendicular(luts, inv_dr, h0, r, h, inv_h)
        out = e * cos_n * inv_h
    return out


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


@numba.njit(cache=True, inline="always")
def _off_axis_tan(
    p: FloatArray, a: FloatArray, dp: FloatArray, da: FloatArray, s: float, x: float, y: float, z: float
) -> float:
    """ρ = r/h of (x, y, z) seen from the pose at fraction s of a sub-step (p + s·dp, axis ∝ a + s·da)."""
    dx = x - p[0] - s * dp[0]
    dy = y - p[1] - s * dp[1]
    dz = z - p[2] - s * dp[2]
    bx, by, bz = a[0] + s * da[0], a[1] + s * da[1], a[2] + s * da[2]
    h = (dx * bx + dy * by + dz * bz) / math.sqrt(bx * bx + by * by + bz * bz)
    if h <= 0.0:
        return 1e30
    return math.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0)) / h


@numba.njit(cache=True, inline="always")
def _crossing(lo: float, hi: float, r_lo: float, r_hi: float, edge: float) -> float:
    """Where ρ, linear from r_lo at s = lo to r_hi at s = hi, crosses ``edge``; 1.0 (outside) when it doesn't."""
    if (r_lo - edge) * (r_hi - edge) >= 0.0:
        return 1.0
    return lo + (hi - lo) * (edge - r_lo) / (r_hi - r_lo)


@numba.njit(cache=True)
def _across_rim(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    edges: FloatArray,
    cuts: FloatArray,
    p: FloatArray,
    a: FloatArray,
    dp: FloatArray,
    da: FloatArray,
    rho: float,
    x: float,
    y: float,
    z: float,
    nx: float,
    ny: float,
    nz: float,
) -> float:
    """Mean irradiance over a sub-step in which a footprint's rim (the step to zero) crosses the point.

    The sub-step s ∈ [−½, ½] is cut where ρ (linear on each half, through its value ``rho`` at s = 0)
    crosses a profile's rim ρ = ``edges[i]``, and each piece takes the midpoint rule, so the step in
    irradiance costs no accuracy. ``cuts`` is scratch space of 2P + 2 values.
    """
    rho_a = _off_axis_tan(p, a, dp, da, -0.5, x, y, z)
    rho_b = _off_axis_tan(p, a, dp, da, 0.5, x, y, z)
    cuts[0] = -0.5
    n_cut = 1
    for i in range(edges.shape[0]):
        for c in (_crossing(-0.5, 0.0, rho_a, rho, edges[i]), _crossing(0.0, 0.5, rho, rho_b, edges[i])):
            if c < 0.5:
                j = n_cut  # insertion sort: a handful of cuts at most
                while cuts[j - 1] > c:
                    cuts[j] = cuts[j - 1]
                    j -= 1
                cuts[j] = c
                n_cut += 1
    cuts[n_cut] = 0.5
    e = 0.0
    for j in range(n_cut):
        piece = cuts[j + 1] - cuts[j]
        if piece > 0.0:
            s = 0.5 * (cuts[j] + cuts[j + 1])
            bx, by, bz = a[0] + s * da[0], a[1] + s * da[1], a[2] + s * da[2]
            inv = 1.0 / math.sqrt(bx * bx + by * by + bz * bz)
            e += piece * irradiance_xyz(
                luts, inv_dr, h0, p[0] + s * dp[0], p[1] + s * dp[1], p[2] + s * dp[2],
                bx * inv, by * inv, bz * inv, x, y, z, nx, ny, nz, True,
            )  # fmt: skip
    return e


@numba.njit(cache=True, inline="always")
def _rim_rhos(luts: FloatArray, inv_dr: FloatArray, h0: FloatArray) -> FloatArray:
    """ρ = r/h where each profile ends (its last radius over its height)."""
    edges = np.empty(h0.shape[0])
    for i in range(h0.shape[0]):
        edges[i] = _last_index(luts) / (inv_dr[i] * h0[i])
    return edges


@numba.njit(cache=True, inline="always")
def _step_reach(rho: float, inv_h: float, move_m: float, turn_rad: float) -> float:
    """How far ρ can move in half a sub-step.

    |Δρ| ≤ (e/h)(1 + ρ) + (1 + ρ²)θ for a move e and a turn θ of the axis, with a factor 1.2 to spare
    (second-order terms). The kernel's skips and :func:`lit_candidates` both use it, so the candidate filter
    drops only what the kernel would skip.
    """
    return 1.2 * (move_m * (1.0 + rho) * inv_h + (1.0 + rho * rho) * turn_rad)


@numba.njit(cache=True, inline="always")
def _near_rim(rho: float, reach: float, edges: FloatArray, single: bool) -> bool:
    """Whether ρ is within ``reach`` of a profile's rim (for one profile: known already)."""
    if single:
        return True
    for i in range(edges.shape[0]):
        if abs(rho - edges[i]) < reach:
            return True
    return False


@numba.njit(cache=True, fastmath=True, nogil=True)
def _accumulate_range(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    steps: FloatArray,
    axis_steps: FloatArray,
    step_bounds: FloatArray,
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
    n_prof = h0.shape[0]
    edges = _rim_rhos(luts, inv_dr, h0)
    edge_min, edge_max = edges.min(), edges.max()
    cuts = np.empty(2 * n_prof + 2)
    single, inv_dr_0, h0_0, last = n_prof == 1, inv_dr[0], h0[0], _last_index(luts)
    for kk in range(lo, hi):
        k = candidates[kk]
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        nx, ny, nz = normals[k, 0], normals[k, 1], normals[k, 2]
        s = 0.0
        for m in range(positions.shape[0]):
            if use_vis and not visible[m, kk]:
                continue
            dx = x - positions[m, 0]
            dy = y - positions[m, 1]
            dz = z - positions[m, 2]
            h = dx * axes[m, 0] + dy * axes[m, 1] + dz * axes[m, 2]
            if h <= 0.0:
                continue
            inv_h = 1.0 / h
            r = math.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0))
            rho = r * inv_h
            reach = _step_reach(rho, inv_h, step_bounds[m, 0], step_bounds[m, 1])
            if rho > edge_max + reach:
                continue  # outside every footprint over the whole sub-step
            if not (rho >= edge_min - reach and _near_rim(rho, reach, edges, single)):
                # _incident written out: its call here runs 1.5x slower (numba's inlining), measured.
                cos_n = -(dx * nx + dy * ny + dz * nz)
                if cos_n > 0.0:
                    if single:
                        e = _scaled(luts, 0, inv_dr_0, h0_0, last, r, inv_h)
                    else:
                        e = _perpendicular(luts, inv_dr, h0, r, h, inv_h)
                    s += weights_s[m] * e * cos_n * inv_h
                continue
            s += weights_s[m] * _across_rim(
                luts, inv_dr, h0, edges, cuts, positions[m], axes[m], steps[m], axis_steps[m], rho, x, y, z, nx, ny, nz
            )
        dose[k] += s


@numba.njit(cache=True, parallel=True, nogil=True)
def _accumulate_parallel(
    luts, inv_dr, h0, positions, axes, steps, axis_steps, step_bounds, weights_s, points, normals, candidates,
    visible, dose,
):  # fmt: skip
    n = candidates.shape[0]
    n_chunks = 64
    for c in numba.prange(n_chunks):
        lo, hi = c * n // n_chunks, (c + 1) * n // n_chunks
        _accumulate_range(
            luts, inv_dr, h0, positions, axes, steps, axis_steps, step_bounds, weights_s, points, normals,
            candidates, visible, dose, lo, hi,
        )  # fmt: skip


def accumulate(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    steps: FloatArray,
    axis_steps: FloatArray,
    weights_s: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    candidates: npt.NDArray[np.intp],
    visible: npt.NDArray[np.bool_],
    dose: FloatArray,
) -> None:
    """dose[c] += Σ_m w_m·∫E dt over sub-step m, for each candidate c; ``visible`` (M, K) masks shadowed pairs.

    Sub-step m is the pose at its middle (``positions``, unit ``axes``) and its whole change (``steps``,
    ``axis_steps``: end minus start); it is integrated with the midpoint rule, except for a point that the
    footprint's rim crosses within the sub-step, where the sub-step is cut at the crossing first.
    ``visible`` with zero rows means everything is visible. Candidates are distinct, so the threads
    never write the same cell.
    """
    step_bounds = step_bounds_of(steps, axis_steps)
    args = (luts, inv_dr, h0, positions, axes, steps, axis_steps, step_bounds, weights_s, points, normals, candidates,
            visible, dose)  # fmt: skip
    if positions.shape[0] * candidates.shape[0] < SERIAL_BELOW:
        _accumulate_range(*args, 0, candidates.shape[0])
    else:
        _accumulate_parallel(*args)


@numba.njit(cache=True, nogil=True)
def lit_candidates(
    luts: FloatArray,
    inv_dr: FloatArray,
    h0: FloatArray,
    positions: FloatArray,
    axes: FloatArray,
    step_bounds: FloatArray,
    points: FloatArray,
    candidates: npt.NDArray[np.intp],
) -> npt.NDArray[np.intp]:
    """The candidates some sub-step's footprint can reach: those :func:`accumulate` may add dose to.

    A candidate is dropped only when, for every sub-step, it lies behind the lamp or beyond every profile's
    rim by more than the sub-step's reach — the kernel's own skips, with a margin — so its dose is the
    same. For the shadow test: a chunk's cone candidates are a quarter more than the points it lights.
    """
    edge_max = _rim_rhos(luts, inv_dr, h0).max()
    out = np.empty(candidates.shape[0], dtype=np.intp)
    count = 0
    for kk in range(candidates.shape[0]):
        k = candidates[kk]
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        for m in range(positions.shape[0]):
            dx = x - positions[m, 0]
            dy = y - positions[m, 1]
            dz = z - positions[m, 2]
            h = dx * axes[m, 0] + dy * axes[m, 1] + dz * axes[m, 2]
            if h <= 0.0:
                continue
            inv_h = 1.0 / h
            rho = math.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0)) * inv_h
            reach = _step_reach(rho, inv_h, step_bounds[m, 0], step_bounds[m, 1])
            if rho <= (edge_max + reach) * (1.0 + 1e-6) + 1e-9:
                out[count] = k
                count += 1
                break
    return out[:count]


def step_bounds_of(steps: FloatArray, axis_steps: FloatArray) -> FloatArray:
    """Half of each sub-step's move and axis turn, shape (M, 2): how far a pose strays from its middle."""
    out = np.empty((steps.shape[0], 2))
    out[:, 0] = 0.5 * np.linalg.norm(steps, axis=1)
    out[:, 1] = 0.5 * np.linalg.norm(axis_steps, axis=1)
    return out


@numba.njit(cache=True, nogil=True)
def merge_starts(
    move: FloatArray, rate: FloatArray, joined: npt.NDArray[np.bool_], max_step: float, steady: float
) -> npt.NDArray[np.bool_]:
    """Where each merged sub-step of an accumulator's sample intervals starts.

    Consecutive intervals are merged while they are ``joined`` (consecutive samples, lamp on), their summed
    ``move`` stays ≤ ``max_step``, and each one's ``rate`` of motion (6-vector per second) differs from the
    first one's by at most ``steady`` times its size. An interval longer than ``max_step`` stands alone.
    """
    n = move.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    total = 0.0
    first = 0
    for k in range(n):
        new = k == 0 or not joined[k] or total + move[k] > max_step
        if not new:
            diff = 0.0
            ref = 0.0
            for c in range(rate.shape[1]):
                diff += (rate[k, c] - rate[first, c]) ** 2
                ref += rate[first, c] ** 2
            new = diff > steady * steady * ref
        if new:
            out[k] = True
            total = 0.0
            first = k
        total += move[k]
    return out


@numba.njit(cache=True, nogil=True)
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
