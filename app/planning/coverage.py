"""Coverage planning: lane spacing, speed and a boustrophedon lamp path that dose the whole region.

Two speed rules share the same lamp model and the same dose accumulator:

* ``paper`` — the seed paper's Algorithm 1: an N×N irradiance kernel, D_min = Σ(centre row)·E_t,
  v = clip(D_min/D_req·V_max, v_min, V_max). It guarantees the dose only on a pass's centre line.
* ``optimal`` (default) — lane spacing, speed and lane-end overshoot chosen from the lamp's cross-track
  dose profile so that the minimum over the whole region (between lanes, at the edges, at lane ends)
  is ≥ D_req x safety margin, at the least total time; then checked on the predicted dose map and
  slowed down where that check falls short.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Literal

import numpy as np
import numpy.typing as npt
from shapely.geometry import box

from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import Occluder, irradiance_square_to_plane_w_per_m2
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.lamp_path import LampPath, LampWaypoints
from app.planning.lane_ends import EndModel
from app.planning.region import Region
from app.planning.surface_grid import SurfaceOffset
from app.planning.timing import time_waypoints

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
SpeedRule = Literal["optimal", "paper"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class CoverageParams:
    """Knobs of the coverage planner."""

    height_m: float = 0.30
    """Working distance from the lamp's face to the surface, along the normal [m]."""
    speed_rule: SpeedRule = "optimal"
    safety_margin: float = 1.05
    """The planned minimum dose is D_req times this (≥ 1)."""
    max_speed_m_per_s: float = 0.5
    """Fastest lamp speed the arm may be asked for over the surface (also the paper's V_max) [m/s]."""
    min_speed_m_per_s: float = 0.01
    """Slowest lamp speed (the paper's v_min) [m/s]."""
    accel_m_per_s2: float = 1.0
    """Lamp acceleration used for run-up, braking and turn-arounds [m/s²] (the arm's joint limits allow
    ~1 m/s² at the lamp; the robot's own timing enforces the joint limits on top)."""
    run_up_m: float = 0.05
    """Straight run before and after each lane's dosing stretch, to be at speed on the surface [m]; at
    least the braking distance v²/(2a). The lamp is slower there, so the run-up only adds dose."""
    run_up_time_s: float = 0.0
    """The run-up is also at least speed x this [s]: a robot whose controller lags by τ cuts the
    turn-around corner by about speed·τ, so with 2τ here the lamp is still on the lane line a run-up
    of speed·τ past the lane's dosing stretch (only that part is credited to the lane ends)."""
    turn_speed_m_per_s: float = 0.25
    """Speed limit on the sidestep between lanes [m/s]."""
    braking_lane_ends: bool = False
    """Lanes brake to rest on the surface instead of running up beyond the region's ends: each lane stops at the
    least offset from the region's end (inside it when the braking lamp's dwell doses the end strip enough;
    ``app/planning/lane_ends.py``) and has no run-up. For drive-along sweeps, whose base brakes on the lane's
    line; arm-driven lanes, whose lagging controller cuts the turn-arounds, keep their run-ups."""
    braking_end_uncredited_s: float = 0.3
    """With braking lane ends: the last this many seconds before each stop are not credited to the lane's end
    (the lane change sets off before the base stops, and a lagging controller stops short) [s]. On the demo table
    with the executor compensating τ = 0.3 s: 0.25 passed with the simulator's lag at 0.35 s but not at 0.4 s
    (78.7 J/m² < D_req 79.7); 0.3 passes at 0.45 s (83.5), as the run-ups did (84.7), for 1.1 s more lamp-on."""
    per_lane_speeds: bool = True
    """Let the layout give each lane its own speed (a linear program; outer lanes typically slower); False
    keeps one speed for all lanes."""
    min_clearance_m: float = 0.10
    """The lamp stays at least this far above anything under its lane (objects on the table) [m]."""
    paper_max_speed_m_per_s: float = 1.0
    """The paper's V_max [m/s]."""
    paper_kernel_cells: int = 21
    paper_cell_m: float = 0.01
    paper_radius_cells: float = 9.0
    paper_row_cells: int = 11
    paper_lane_spacing_m: float | None = None
    """The paper rule's lane spacing [m]; None: one kernel row apart, paper_row_cells x paper_cell_m (11 cm).
    The seed system's own waypoint generator swept lanes 2 cm apart (``bench/bench_seed.py`` runs it so)."""

    def __post_init__(self) -> None:
        if not 0.02 <= self.height_m <= 2.0:
            raise InputError(f"working height {self.height_m} m is not allowed: use 0.02 … 2.0 m")
        if self.speed_rule not in ("optimal", "paper"):
            raise InputError(f"speed rule {self.speed_rule!r} unknown: use 'optimal' or 'paper'")
        if not self.safety_margin >= 1.0:
            raise InputError(f"safety margin {self.safety_margin} must be ≥ 1")
        if not 0 < self.min_speed_m_per_s <= self.max_speed_m_per_s:
            raise InputError(
                f"speeds must satisfy 0 < min ({self.min_speed_m_per_s}) ≤ max ({self.max_speed_m_per_s}) m/s"
            )
        if self.run_up_m < 0 or self.run_up_time_s < 0 or not self.accel_m_per_s2 > 0:
            raise InputError("run-up must be ≥ 0 m and acceleration > 0 m/s²")
        if self.paper_lane_spacing_m is not None and not 0.001 <= self.paper_lane_spacing_m <= 1.0:
            raise InputError(f"paper lane spacing {self.paper_lane_spacing_m} m is not allowed: use 0.001 … 1.0 m")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PaperSpeed:
    """The paper's Algorithm 1 for one lamp, height and dose."""

    kernel_w_per_m2: FloatArray
    """The N×N irradiance kernel (zero beyond the kernel radius) [W/m²]."""
    d_min_j_per_m2: float
    """Σ(centre row's middle cells)·E_t at V_max [J/m²]."""
    speed_m_per_s: float
    scale_factor: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class Lane:
    """One dosing stretch: from (u_start, v) to (u_end, v) in the plane frame, including overshoot."""

    v_m: float
    u_start_m: float
    u_end_m: float
    lamp_height_m: float
    """Lamp height above the plane along its normal for this lane [m]."""
    speed_m_per_s: float
    """The lamp's speed along this lane's dosing stretch [m/s] (outer lanes may be slower than inner ones)."""
    slow_stretches: tuple[tuple[float, float, float], ...] = ()
    """(u_from [m], u_to [m], speed [m/s]) stretches where the lane runs slower than ``speed_m_per_s`` (over an
    object on the surface: the rest of the lane keeps its speed)."""

    def stops(self, u_a_m: float, u_b_m: float) -> tuple[list[float], list[float]]:
        """The lane from u_a to u_b (either way): breakpoints [m] and each segment's speed [m/s]."""
        lo, hi = min(u_a_m, u_b_m), max(u_a_m, u_b_m)
        inner = sorted(min(max(x, lo), hi) for st in self.slow_stretches for x in st[:2])
        cuts = [lo]
        for x in [*inner, hi]:
            if x - cuts[-1] > 1e-6:
                cuts.append(x)
        cuts[-1] = hi
        speeds = []
        for x0, x1 in itertools.pairwise(cuts):
            mid = 0.5 * (x0 + x1)
            speeds.append(min([self.speed_m_per_s] + [v for a, b, v in self.slow_stretches if a <= mid <= b]))
        if u_a_m > u_b_m:
            return cuts[::-1], speeds[::-1]
        return cuts, speeds


@dataclasses.dataclass(frozen=True, kw_only=True)
class CoveragePlan:
    """Where and how fast the lamp goes."""

    rule: SpeedRule
    speed_m_per_s: float
    """The fastest lane's speed [m/s] (each lane has its own: ``Lane.speed_m_per_s``)."""
    lane_spacing_m: float
    overshoot_m: float
    run_up_m: float
    lanes: tuple[Lane, ...]
    waypoints: LampWaypoints
    path: LampPath
    """The planned timed lamp path (Cartesian timing with the lamp's acceleration limit)."""
    speed_notes: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        """Planned duration [s]."""
        return self.path.duration_s


def _perpendicular_map(lamp: Lamp, height_m: float, step_m: float) -> tuple[FloatArray, FloatArray]:
    """(axis coordinates, E[x, y]) on a plane square to the lamp at ``height_m``, from the one irradiance function."""
    radius = lamp.footprint_radius_m(height_m)
    c = np.arange(-radius - step_m, radius + 2 * step_m, step_m)
    xx, yy = np.meshgrid(c, c, indexing="ij")
    return c, irradiance_square_to_plane_w_per_m2(lamp, height_m, xx, yy)


def cross_track_profile(lamp: Lamp, height_m: float, *, step_m: float = 0.001) -> tuple[FloatArray, FloatArray]:
    """g(y) = ∫E(x, y) dx: one straight pass at 1 m/s gives the dose g(y) at cross-track offset y.

    Returns:
        (y [m], g [J/m² at 1 m/s]).
    """
    c, e = _perpendicular_map(lamp, height_m, step_m)
    return c, np.asarray(np.trapezoid(e, c, axis=0), dtype=np.float64)


def paper_speed(lamp: Lamp, height_m: float, required_dose_j_per_m2: float, params: CoverageParams) -> PaperSpeed:
    """The seed paper's Algorithm 1 (kernel of ``paper_kernel_cells``², radius in cells, centre row's middle cells)."""
    n, cell = params.paper_kernel_cells, params.paper_cell_m
    centre = n // 2
    idx = np.arange(n) - centre
    ii, jj = np.meshgrid(idx, idx, indexing="ij")
    radius_cells = np.hypot(ii, jj)
    e = irradiance_square_to_plane_w_per_m2(lamp, height_m, ii * cell, jj * cell)
    kernel = np.where(radius_cells <= params.paper_radius_cells, e, 0.0)
    half = params.paper_row_cells // 2
    v_max = params.paper_max_speed_m_per_s
    exposure_time_s = cell / v_max  # E_t = e_size / V_max
    d_min = float(kernel[centre, centre - half : centre + half + 1].sum() * exposure_time_s)
    sf = d_min / required_dose_j_per_m2
    v = float(np.clip(sf * v_max, params.min_speed_m_per_s, v_max))
    return PaperSpeed(kernel_w_per_m2=kernel, d_min_j_per_m2=d_min, speed_m_per_s=v, scale_factor=sf)


def _lane_dose(g_y: npt.ArrayLike, g: npt.ArrayLike, offsets: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
    """Σ_i g(y − offset_i) for every y (g zero outside its support). offsets (..., n) → (..., len(y))."""
    y, offsets = np.asarray(y, dtype=np.float64), np.asarray(offsets, dtype=np.float64)
    rel = y[..., None, :] - offsets[..., :, None]
    return np.interp(rel, np.asarray(g_y), np.asarray(g), left=0.0, right=0.0).sum(axis=-2)


def _sidestep_time_s(dist_m: float, v_m_per_s: float, a_m_per_s2: float) -> float:
    if dist_m <= v_m_per_s**2 / a_m_per_s2:
        return 2.0 * np.sqrt(dist_m / a_m_per_s2)
    return dist_m / v_m_per_s + v_m_per_s / a_m_per_s2


def _run_up_m(params: CoverageParams, speed_m_per_s: float) -> float:
    """Run-up before and after a lane [m]: the set distance, the braking distance, and speed x run_up_time_s."""
    return max(params.run_up_m, speed_m_per_s**2 / (2 * params.accel_m_per_s2), speed_m_per_s * params.run_up_time_s)


def _end_model(lamp: Lamp, params: CoverageParams) -> EndModel | None:
    """The braking lane ends' dose model, or None when the lanes run up beyond the region's ends."""
    if not params.braking_lane_ends:
        return None
    return EndModel(lamp, params.height_m, uncredited_s=params.braking_end_uncredited_s)


def _optimal_layout(
    lamp: Lamp, params: CoverageParams, target_dose_j_per_m2: float, width_m: float, length_m: float
) -> tuple[int, float, float, float]:
    """(lanes, spacing [m], speed [m/s], overshoot [m]) of the least estimated time with every dose ≥ the target."""
    c, e = _perpendicular_map(lamp, params.height_m, 0.002)
    g = np.trapezoid(e, c, axis=0)
    # F[o, y]: dose at 1 m/s collected from a pass that stops o beyond the point (cumulative in x).
    cum = np.concatenate([np.zeros((1, e.shape[1])), np.cumsum(0.5 * (e[1:] + e[:-1]) * np.diff(c)[:, None], axis=0)])
    radius = lamp.footprint_radius_m(params.height_m)
    y = np.linspace(-width_m / 2, width_m / 2, max(3, int(width_m / 0.002) + 1))
    best: tuple[float, int, float, float, float] | None = None
    n_lo = max(1, int(np.floor(width_m / (2 * radius))))
    n_hi = max(n_lo, min(int(np.ceil(width_m / 0.01)) + 1, n_lo + 40))
    a = params.accel_m_per_s2
    ends = _end_model(lamp, params)
    best_n_total: dict[int, float] = {}
    for n in range(n_lo, n_hi + 1):
        if (
            best is not None
            and n >= best[1] + 4
            and all(best_n_total.get(m, np.inf) > 1.1 * best[0] for m in range(n - 3, n))
        ):
            break  # three more lanes in a row were all ≥ 10 % slower: more lanes only take longer
        if n == 1:
            spacings = np.array([0.0])
        else:
            spacings = np.linspace(0.2 * width_m / (n - 1), min(2 * radius, 1.6 * width_m / (n - 1)), 48)
        offsets = (np.arange(n) - (n - 1) / 2)[None, :] * spacings[:, None]
        g_min = _lane_dose(c, g, offsets, y).min(axis=1)
        for k in np.argsort(-g_min)[:3]:
            if g_min[k] <= 0:
                continue
            s = float(spacings[k])
            v_side = min(params.max_speed_m_per_s, g_min[k] / target_dose_j_per_m2)
            # Braking ends: lanes at the cross-track speed, stopping where the braking lamp still doses the ends.
            t_stop = (
                None if ends is None else ends.stop_offset_m(offsets[k], np.full(n, v_side), a, y, target_dose_j_per_m2)
            )
            for o in np.linspace(0.0, radius, 17) if ends is None else ([] if t_stop is None else [t_stop]):
                # The lamp is at or below the lane speed over the run-up, so a lane end collects at
                # least F(o + run-up); run-up is at least the braking distance.
                if ends is None:
                    credited = o + _run_up_m(params, v_side) - v_side * params.run_up_time_s / 2
                    f_o = cum[np.searchsorted(c, min(max(credited, 0.0), c[-1]))]
                    v = min(v_side, _lane_dose(c, f_o, offsets[k], y).min() / target_dose_j_per_m2)
                    lane_t = (length_m + 2 * o) / v + 4 * _run_up_m(params, v) / v
                else:  # a lane from rest to rest: v/a longer than at constant speed
                    v = v_side
                    lane_t = max(length_m + 2 * o, 0.0) / v + v / a
                if v < params.min_speed_m_per_s:
                    continue
                total = n * lane_t + (n - 1) * _sidestep_time_s(max(s, 1e-3), params.turn_speed_m_per_s, a)
                best_n_total[n] = min(best_n_total.get(n, np.inf), total)
                if best is None or total < best[0]:
                    best = (total, n, s, v, float(o))
    if best is None:
        raise InputError(
            f"no lane layout reaches {target_dose_j_per_m2:.1f} J/m² at ≥ {params.min_speed_m_per_s} m/s: lower the"
            " dose or the height, or allow a slower minimum speed"
        )
    return best[1], best[2], best[3], best[4]


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Layout:
    offsets_m: FloatArray
    """Lane positions across the region, relative to the middle of its width [m]."""
    speeds_m_per_s: FloatArray
    """Speed of each lane [m/s]."""
    overshoot_m: float


def _weighted_layout(
    lamp: Lamp, params: CoverageParams, target_dose_j_per_m2: float, width_m: float, length_m: float
) -> _Layout:
    """Lane positions and per-lane speeds: the uniform layout of ``_optimal_layout``, then a linear program.

    Dose is linear in each lane's time per metre w_j = 1/v_j: Σ_j w_j·g(y − y_j) between lanes and
    Σ_j w_j·F_o(y − y_j) at the lane ends must be ≥ the target, and Σ_j w_j (x lane length) is the time on
    the lanes. For evenly spaced lanes with the outermost ones moved in from the edges by a few insets,
    the LP picks the speeds (typically the outer lanes slower, so they need not stand beyond the edges);
    the fastest layout, counting the sidesteps, wins. The uniform single-speed layout is one of the
    candidates, so this never plans slower than it.
    """
    from scipy.optimize import linprog

    n, spacing, speed, overshoot = _optimal_layout(lamp, params, target_dose_j_per_m2, width_m, length_m)
    uniform = _Layout(
        offsets_m=np.asarray((np.arange(n) - (n - 1) / 2) * spacing, dtype=np.float64),
        speeds_m_per_s=np.full(n, speed),
        overshoot_m=overshoot,
    )
    if n < 2 or not params.per_lane_speeds:
        return uniform
    c, e = _perpendicular_map(lamp, params.height_m, 0.002)
    g = np.trapezoid(e, c, axis=0)
    cum = np.concatenate([np.zeros((1, e.shape[1])), np.cumsum(0.5 * (e[1:] + e[:-1]) * np.diff(c)[:, None], axis=0)])
    run_up = _run_up_m(params, speed)
    credited = overshoot + run_up - speed * params.run_up_time_s / 2
    f_o = cum[np.searchsorted(c, min(max(credited, 0.0), c[-1]))]
    y = np.linspace(0.0, width_m / 2, max(3, int(width_m / 0.004) + 1))  # symmetric layouts: half the width
    lane_len = length_m + 2 * overshoot + 4 * run_up
    side_t = _sidestep_time_s(max(spacing, 1e-3), params.turn_speed_m_per_s, params.accel_m_per_s2)
    best_t = lane_len * n / speed + (n - 1) * side_t
    ends = _end_model(lamp, params)
    y_full = np.concatenate([-y[:0:-1], y])
    if ends is not None:  # braking ends: the LP holds the middle, the stop offset then the ends
        best_t = n * (max(length_m + 2 * overshoot, 0.0) / speed + speed / params.accel_m_per_s2) + (n - 1) * side_t
    best = uniform
    bounds = (1.0 / params.max_speed_m_per_s, 1.0 / params.min_speed_m_per_s)
    for m in (n - 1, n):
        if m < 2:
            continue
        s_even = width_m / (m - 1)
        for inset in np.linspace(-0.1 * s_even, 0.45 * s_even, 6):
            pos = np.linspace(-width_m / 2 + inset, width_m / 2 - inset, m)
            k = np.minimum(np.arange(m), m - 1 - np.arange(m))
            half = (m + 1) // 2
            rows = y.size if ends is not None else 2 * y.size
            A = np.zeros((rows, half))
            for j in range(m):
                A[: y.size, k[j]] += np.interp(y - pos[j], c, g, left=0.0, right=0.0)
                if ends is None:
                    A[y.size :, k[j]] += np.interp(y - pos[j], c, f_o, left=0.0, right=0.0)
            cost = np.bincount(k, minlength=half).astype(float)
            res = linprog(cost, A_ub=-A, b_ub=np.full(rows, -target_dose_j_per_m2), bounds=bounds, method="highs")
            if res.status != 0:
                continue
            side = (m - 1) * _sidestep_time_s(pos[1] - pos[0], params.turn_speed_m_per_s, params.accel_m_per_s2)
            speeds = 1.0 / res.x[k]
            stop = overshoot
            if ends is not None:
                t_stop = ends.stop_offset_m(pos, speeds, params.accel_m_per_s2, y_full, target_dose_j_per_m2)
                if t_stop is None:
                    continue
                stop = t_stop
                t = float(np.sum(max(length_m + 2 * stop, 0.0) / speeds + speeds / params.accel_m_per_s2)) + side
            else:
                t = lane_len * float(res.fun) + side
            if t < best_t * 0.999:
                best_t = t
                best = _Layout(offsets_m=pos, speeds_m_per_s=speeds, overshoot_m=stop)
    return best


def _lane_intervals(region: Region, v_m: float, half_band_m: float) -> list[tuple[float, float]]:
    """The polygon's u-extents within the band v ± half_band (merged pieces), in increasing u."""
    u0, v0, u1, v1 = region.shape.bounds
    lo, hi = max(v_m - half_band_m, v0), min(v_m + half_band_m, v1)
    if hi - lo < 1e-9:
        lo, hi = max(min(v_m, v1), v0) - 1e-6, max(min(v_m, v1), v0) + 1e-6
    piece = region.shape.intersection(box(u0 - 1, lo, u1 + 1, hi))
    geoms = [g for g in getattr(piece, "geoms", [piece]) if not g.is_empty and g.area > 0]
    return sorted((g.bounds[0], g.bounds[2]) for g in geoms)


def _merge(intervals: list[tuple[float, float]], gap_m: float) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in intervals:
        if out and a - out[-1][1] <= gap_m:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _lane_height(
    region: Region,
    v_m: float,
    u_a: float,
    u_b: float,
    params: CoverageParams,
    surface_offset: SurfaceOffset | None,
    half_band_m: float,
) -> float:
    """Lamp height above the plane for a lane: working height above the real surface, raised over objects."""
    if surface_offset is None:
        return params.height_m
    uu, vv = np.meshgrid(np.arange(u_a, u_b + 1e-9, 0.01), np.linspace(v_m - half_band_m, v_m + half_band_m, 5))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    uv = uv[region.contains_uv(uv)] if np.any(region.contains_uv(uv)) else uv
    lift = region.plane.to_world(np.column_stack([uv, np.full(len(uv), params.height_m + 0.5)]))
    drop = surface_offset(lift, -region.plane.normal)
    rise = params.height_m + 0.5 - drop[np.isfinite(drop)]
    if rise.size == 0:
        return params.height_m
    return float(max(np.median(rise) + params.height_m, rise.max() + params.min_clearance_m))


def build_waypoints(region: Region, lanes: list[Lane], run_up_m: float, turn_speed_m_per_s: float) -> LampWaypoints:
    """Boustrophedon waypoints: each lane (at its own speed) with run-up before and after, sidesteps between lanes."""
    pts: list[FloatArray] = []
    speeds: list[float] = []
    surf: list[bool] = []
    for i, lane in enumerate(lanes):
        forward = i % 2 == 0
        a, b = (lane.u_start_m, lane.u_end_m) if forward else (lane.u_end_m, lane.u_start_m)
        sgn = 1.0 if forward else -1.0
        us, seg_v = lane.stops(a, b)
        seg_on = [True] * len(seg_v)
        if run_up_m > 0:
            us = [a - sgn * run_up_m, *us, b + sgn * run_up_m]
            seg_v = [lane.speed_m_per_s, *seg_v, lane.speed_m_per_s]
            seg_on = [False, *seg_on, False]
        lane_pts = region.plane.to_world(
            np.column_stack([us, np.full(len(us), lane.v_m), np.full(len(us), lane.lamp_height_m)])
        )
        if pts:
            speeds.append(turn_speed_m_per_s)
            surf.append(False)
        for k, p in enumerate(lane_pts):
            pts.append(p)
            if k < len(lane_pts) - 1:
                speeds.append(seg_v[k])
                surf.append(seg_on[k])
    positions = np.asarray(pts)
    axes = np.tile(-region.plane.normal, (len(positions), 1))
    keep = np.concatenate([[True], np.linalg.norm(np.diff(positions, axis=0), axis=1) > 1e-9])
    positions, axes = positions[keep], axes[keep]
    seg_keep = keep[1:]
    return LampWaypoints(
        positions_m=positions,
        axes=axes,
        speed_m_per_s=np.asarray(speeds)[seg_keep],
        on_surface=np.asarray(surf)[seg_keep],
    )


OBJECT_RISE_M = 0.005
"""A grid cell dropped farther than this off the region's plane is on an object (the dose check keeps it) [m].
Above the sensor's noise: the demo scan puts half the table's cells 1–3 mm off the fitted plane (1 mm here
kept 12 751 of its 26 096 cells, 5 mm keeps the 192 on the mug and the box)."""


def _check_cells(surface: SurfaceSamples, region: Region, *, stride: int = 4, band_m: float = 0.03) -> SurfaceSamples:
    """The region cells the planner's dose check looks at.

    On a plane grid: every cell near the region's edge or off the plane (on an object), and elsewhere every
    ``stride``-th cell along the lanes (there the dose is steady) but every cell across them (there it
    ripples). Otherwise all of the region's samples.
    """
    mask = surface.region_mask
    if surface.grid_shape is None or surface.cell_m is None:
        keep = mask
    else:
        from scipy.ndimage import distance_transform_edt

        rows, cols = surface.grid_shape
        inside = mask.reshape(rows, cols)
        # asarray: with the defaults only the distances come back (the stub's return type also has the indices)
        distance_cells = np.asarray(distance_transform_edt(np.pad(inside, 1)))
        near_edge = distance_cells[1:-1, 1:-1] * surface.cell_m <= band_m
        off_plane = np.abs(region.plane.to_plane(surface.points_m)[:, 2].reshape(rows, cols)) > OBJECT_RISE_M
        lanes_u = region.plane.T_world_plane[:3, 0]
        grid_u = np.eye(3)[0] if surface.T_world_grid is None else surface.T_world_grid[:3, 0]
        along = abs(float(lanes_u @ grid_u))
        if along > 0.999:  # lanes along the grid's columns: thin out the columns
            thin = (np.arange(cols) % stride == 0)[None, :]
        elif along < 0.001:  # lanes along the grid's rows
            thin = (np.arange(rows) % stride == 0)[:, None]
        else:
            thin = np.ones((rows, cols), dtype=bool)
        keep = (inside & (near_edge | off_plane | thin)).reshape(-1)
    return SurfaceSamples(points_m=surface.points_m[keep], normals=surface.normals[keep], area_m2=surface.area_m2[keep])


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Rows:
    """A speed rule's lane layout across the region: where the rows of lanes run and how fast."""

    offsets_m: FloatArray
    """Each row's v in the plane frame [m]."""
    speeds_m_per_s: FloatArray
    """Each row's speed [m/s]."""
    spacing_m: float
    overshoot_m: float
    run_up_m: float
    notes: tuple[str, ...] = ()

    @property
    def speed_m_per_s(self) -> float:
        """The fastest row's speed [m/s]."""
        return float(self.speeds_m_per_s.max())


def _paper_rows(region: Region, lamp: Lamp, required_dose_j_per_m2: float, params: CoverageParams) -> _Rows:
    """The paper's rule: one speed from Algorithm 1, rows one kernel row (or paper_lane_spacing_m) apart, centred."""
    _, v0, _, v1 = region.shape.bounds
    ps = paper_speed(lamp, params.height_m, required_dose_j_per_m2, params)
    spacing = params.paper_row_cells * params.paper_cell_m
    if params.paper_lane_spacing_m is not None:
        spacing = params.paper_lane_spacing_m
    n = max(1, int(np.ceil((v1 - v0) / spacing - 1e-9)))
    offsets = v0 + spacing / 2 + spacing * np.arange(n)
    offsets += (v1 - offsets[-1] - spacing / 2) / 2 if n > 1 else (v0 + v1) / 2 - offsets[0]
    return _Rows(
        offsets_m=offsets,
        speeds_m_per_s=np.full(n, ps.speed_m_per_s),
        spacing_m=spacing,
        overshoot_m=0.0,
        run_up_m=0.0,
        notes=(f"paper rule: D_min = {ps.d_min_j_per_m2:.2f} J/m² at V_max, SF = {ps.scale_factor:.3f}",),
    )


def _optimal_rows(region: Region, lamp: Lamp, required_dose_j_per_m2: float, params: CoverageParams) -> _Rows:
    """The optimal rule: the fastest layout (per-lane speeds) with the whole region ≥ D_req x margin."""
    u0, v0, u1, v1 = region.shape.bounds
    layout = _weighted_layout(lamp, params, required_dose_j_per_m2 * params.safety_margin, v1 - v0, u1 - u0)
    offsets = (v0 + v1) / 2 + layout.offsets_m
    speed = float(layout.speeds_m_per_s.max())
    return _Rows(
        offsets_m=offsets,
        speeds_m_per_s=layout.speeds_m_per_s,
        spacing_m=float(np.min(np.diff(offsets))) if offsets.size > 1 else 0.0,
        overshoot_m=layout.overshoot_m,
        run_up_m=0.0 if params.braking_lane_ends else _run_up_m(params, speed),
    )


def _lanes_on_rows(
    region: Region, rows: _Rows, params: CoverageParams, surface_offset: SurfaceOffset | None
) -> tuple[list[Lane], IntArray]:
    """Each row's lanes (one per piece of the polygon along it, at its working height), and each lane's row.

    Raises:
        InputError: No lane crosses the region.
    """
    _, v0, _, v1 = region.shape.bounds
    n, overshoot, run_up = rows.offsets_m.size, rows.overshoot_m, rows.run_up_m
    half_band = max(rows.spacing_m / 2, 1e-3) if n > 1 else (v1 - v0) / 2 + 1e-6
    lanes: list[Lane] = []
    for v_lane, v_speed in zip(rows.offsets_m, rows.speeds_m_per_s, strict=True):
        for a, b in _merge(_lane_intervals(region, float(v_lane), half_band), max(2 * (overshoot + run_up), 0.0)):
            h = _lane_height(region, float(v_lane), a, b, params, surface_offset, half_band)
            # A lane braking inside the region (overshoot < 0) keeps at least 2 cm of length.
            o = max(overshoot, -(b - a) / 2 + 0.01)
            lanes.append(
                Lane(v_m=float(v_lane), u_start_m=a - o, u_end_m=b + o, lamp_height_m=h,
                     speed_m_per_s=float(v_speed))
            )  # fmt: skip
    if not lanes:
        raise InputError("the region is empty: no lane crosses it")
    row_of_lane = np.array([int(np.argmin(np.abs(rows.offsets_m - ln.v_m))) for ln in lanes])
    return lanes, row_of_lane


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Timed:
    """Lanes at their final speeds, their waypoints and the timed lamp path."""

    lanes: list[Lane]
    waypoints: LampWaypoints
    path: LampPath


@dataclasses.dataclass(kw_only=True)
class _Stretches:
    """Per row of lanes: the stretch along u that runs slower, and how much slower than the row."""

    lo_m: FloatArray
    hi_m: FloatArray
    factor: FloatArray
    """Speed in the stretch / the row's speed (1: no stretch)."""


def _localise(
    d_ratio: FloatArray,
    row_of_cell: IntArray,
    u_cells: FloatArray,
    row_ratio: FloatArray,
    lane_length_m: FloatArray,
    reach_m: float,
    stretches: _Stretches,
) -> FloatArray:
    """Rows whose shortfall lies along a short stretch (an object) slow that stretch alone (updates ``stretches``).

    Returns:
        The factor each row's whole speed is scaled by (its cells outside the stretch set it).
    """
    f = np.clip(row_ratio / 1.005, 0.5, 2.0)
    for r in range(row_ratio.size):
        mine = row_of_cell == r
        if not mine.any():
            continue
        typical = float(np.median(d_ratio[mine]))
        low = mine & (d_ratio < min(typical, float(np.median(row_ratio))) / 1.01)
        if not low.any():
            continue
        lo = float(u_cells[low].min()) - reach_m
        hi = float(u_cells[low].max()) + reach_m
        if stretches.factor[r] < 1.0:
            lo, hi = min(lo, float(stretches.lo_m[r])), max(hi, float(stretches.hi_m[r]))
        outside = mine & ((u_cells < lo) | (u_cells > hi))
        if hi - lo > 0.6 * lane_length_m[r] or not outside.any():
            continue
        out_ratio = float(d_ratio[outside].min())
        if row_ratio[r] >= out_ratio / 1.01:
            continue
        f[r] = np.clip(out_ratio / 1.005, 0.5, 2.0)
        stretches.lo_m[r], stretches.hi_m[r] = lo, hi
        stretches.factor[r] = float(np.clip(stretches.factor[r] * row_ratio[r] / out_ratio, 0.5, 1.0))
    return f


def _timed_lanes(
    region: Region,
    base_lanes: list[Lane],
    row_of_lane: IntArray,
    f_rows: FloatArray,
    run_up_m: float,
    params: CoverageParams,
    stretches: _Stretches | None = None,
) -> _Timed:
    """Lanes, waypoints and timed path with each row of lanes' speed scaled by its factor (and its stretch's).

    Raises:
        InputError: A lane would have to run below the minimum speed.
    """
    v_cap = params.max_speed_m_per_s
    scaled = []
    for i, ln in enumerate(base_lanes):
        r = row_of_lane[i]
        v = float(min(ln.speed_m_per_s * f_rows[r], v_cap))
        slow: tuple[tuple[float, float, float], ...] = ()
        if stretches is not None and stretches.factor[r] < 1.0:
            slow = ((float(stretches.lo_m[r]), float(stretches.hi_m[r]), v * float(stretches.factor[r])),)
        scaled.append(dataclasses.replace(ln, speed_m_per_s=v, slow_stretches=slow))
    slowest = min([ln.speed_m_per_s for ln in scaled] + [st[2] for ln in scaled for st in ln.slow_stretches])
    if slowest < params.min_speed_m_per_s:
        raise InputError(
            f"the region needs a lamp speed of {slowest:.4f} m/s, below the minimum {params.min_speed_m_per_s} m/s"
        )
    wp = build_waypoints(region, scaled, run_up_m, min(params.turn_speed_m_per_s, params.max_speed_m_per_s))
    return _Timed(lanes=scaled, waypoints=wp, path=time_waypoints(wp, accel_m_per_s2=params.accel_m_per_s2))


def _refine_speeds(
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    rows: _Rows,
    base_lanes: list[Lane],
    row_of_lane: IntArray,
    timed: _Timed,
    *,
    surface: SurfaceSamples,
    occluder: Occluder | None,
    max_refinements: int,
    notes: list[str],
) -> _Timed:
    """Check the predicted dose on the region and slow the rows of lanes that fall short (appends to ``notes``)."""
    n = rows.offsets_m.size
    f_rows = np.ones(n)
    target = required_dose_j_per_m2 * params.safety_margin
    cells = _check_cells(surface, region)
    v_cells = region.plane.to_plane(cells.points_m)[:, 1]
    row_of_cell = np.argmin(np.abs(v_cells[:, None] - rows.offsets_m[None, :]), axis=1)
    # Sweeps slow a row only over the stretch where it falls short (an object), the rest of the lane at speed.
    stretches = None
    if params.braking_lane_ends:
        stretches = _Stretches(lo_m=np.zeros(n), hi_m=np.zeros(n), factor=np.ones(n))
        u_cells = region.plane.to_plane(cells.points_m)[:, 0]
        lane_length = np.zeros(n)
        np.add.at(lane_length, row_of_lane, [ln.u_end_m - ln.u_start_m for ln in base_lanes])
        reach = lamp.footprint_radius_m(params.height_m)
    for it in range(max_refinements):
        acc = DoseAccumulator(lamp, cells, occluder=occluder)
        acc.add_path(timed.path)
        d = acc.dose_j_per_m2
        dmin = float(d.min())
        fastest = max(ln.speed_m_per_s for ln in timed.lanes)
        if target * (1 - 1e-3) <= dmin <= target * 1.02 or (dmin > target and fastest >= params.max_speed_m_per_s):
            break
        if dmin <= 0:
            notes.append("part of the region gets no light from the planned path (shadowed or out of the cone)")
            break
        row_ratio = np.full(n, np.inf)
        np.minimum.at(row_ratio, row_of_cell, d / target)
        row_ratio[~np.isfinite(row_ratio)] = dmin / target  # rows with no cell of their own
        if row_ratio.max() / row_ratio.min() > 1.03 and it < max_refinements - 1:
            # Some lanes fall short more than others (raised over an object, or the polygon's shape):
            # slow those lanes alone (or their stretch over the object), then check again.
            if stretches is not None:
                f_rows = f_rows * _localise(d / target, row_of_cell, u_cells, row_ratio, lane_length, reach, stretches)  # pyright: ignore[reportPossiblyUnboundVariable]
            else:
                f_rows = f_rows * np.clip(row_ratio / 1.005, 0.5, 2.0)
            notes.append(
                f"predicted minimum {dmin:.1f} J/m² vs {target:.1f}: lane speeds set row by row"
                f" ({min(ln.speed_m_per_s for ln in timed.lanes):.3f} … {fastest:.3f} m/s before)"
            )
            timed = _timed_lanes(region, base_lanes, row_of_lane, f_rows, rows.run_up_m, params, stretches)
            continue
        # Dose scales as 1/speed when every lane scales alike: aim 0.5 % above the target.
        ratio = dmin / (target * 1.005)
        if dmin < target:
            notes.append(f"predicted minimum {dmin:.1f} J/m² < {target:.1f}: every lane {1 / ratio:.3f}x slower")
        f_rows = f_rows * ratio
        timed = _timed_lanes(region, base_lanes, row_of_lane, f_rows, rows.run_up_m, params, stretches)
        # Every cell of the region is dosed at its lanes' speed (run-ups lie outside it and only slow
        # down), so its dose scales exactly as 1/speed: a small correction needs no second check.
        # The job's predicted map, computed from the final path, is the verdict's anyway.
        if abs(ratio - 1.0) <= 0.10:
            break
    return timed


def plan_coverage(
    region: Region,
    lamp: Lamp,
    required_dose_j_per_m2: float,
    params: CoverageParams,
    *,
    surface: SurfaceSamples | None = None,
    surface_offset: SurfaceOffset | None = None,
    occluder: Occluder | None = None,
    max_refinements: int = 4,
) -> CoveragePlan:
    """Plan lanes, speed and the timed lamp path for a region: the rule's layout, its lanes, the dose check.

    Args:
        region: The region (its plane frame's u axis is the lane direction).
        lamp: The lamp model.
        required_dose_j_per_m2: D_req.
        params: Planner knobs.
        surface: When given (the region grid or the real surface points), the optimal rule checks the
            predicted dose there and slows down until its minimum over the region is ≥ D_req x margin.
        surface_offset: World-model query putting lanes at working height above the real surface.
        occluder: World-model ray caster used for that check.
        max_refinements: How often the check may lower the speed.

    Raises:
        InputError: D_req ≤ 0, no layout reaches it, or no lane crosses the region.
    """
    if not required_dose_j_per_m2 > 0:
        raise InputError(f"required dose must be > 0 J/m²; got {required_dose_j_per_m2}")
    layout = _paper_rows if params.speed_rule == "paper" else _optimal_rows
    rows = layout(region, lamp, required_dose_j_per_m2, params)
    notes = list(rows.notes)
    base_lanes, row_of_lane = _lanes_on_rows(region, rows, params, surface_offset)
    timed = _timed_lanes(region, base_lanes, row_of_lane, np.ones(rows.offsets_m.size), rows.run_up_m, params)
    speed = rows.speed_m_per_s
    if params.speed_rule == "optimal" and surface is not None:
        timed = _refine_speeds(
            region, lamp, required_dose_j_per_m2, params, rows, base_lanes, row_of_lane, timed,
            surface=surface, occluder=occluder, max_refinements=max_refinements, notes=notes,
        )  # fmt: skip
        speed = max(ln.speed_m_per_s for ln in timed.lanes)
    return CoveragePlan(
        rule=params.speed_rule,
        speed_m_per_s=speed,
        lane_spacing_m=rows.spacing_m,
        overshoot_m=rows.overshoot_m,
        run_up_m=rows.run_up_m,
        lanes=tuple(timed.lanes),
        waypoints=timed.waypoints,
        path=timed.path,
        speed_notes=tuple(notes),
    )
