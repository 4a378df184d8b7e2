"""Cartesian timing of a lamp waypoint path: speed limits per segment, bounded acceleration, stops at corners."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.compiled import numba
from app.exceptions import InputError
from app.lamp_path import LampPath, LampWaypoints

FloatArray = npt.NDArray[np.float64]
_CORNER_COS = np.cos(np.deg2rad(1.0))
"""Segments meeting at more than 1° form a corner, where the lamp stops (a sharp turn cannot be flown)."""


def _strokes(waypoints: LampWaypoints) -> list[tuple[int, int]]:
    """(first, last) waypoint index of each run between corners."""
    d = np.diff(waypoints.positions_m, axis=0)
    lengths = np.linalg.norm(d, axis=1)
    u = d / np.maximum(lengths, 1e-12)[:, None]
    cuts = [0]
    for i in range(1, len(u)):
        if float(u[i - 1] @ u[i]) < _CORNER_COS:
            cuts.append(i)
    cuts.append(len(u))
    return [(cuts[j], cuts[j + 1]) for j in range(len(cuts) - 1)]


@numba.njit(cache=True)
def _speed_passes(v, two_a_ds):  # pragma: no cover - compiled
    """The forward and backward passes in place: v² changes by at most ``two_a_ds`` per step.

    Compiled: as a Python loop over ~10⁴ steps per stroke it was 0.3–1.9 s of a table's plan (the same
    operations in the same order, so the same numbers).
    """
    n = v.shape[0]
    for i in range(1, n):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + two_a_ds))
    for i in range(n - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + two_a_ds))


def time_waypoints(
    waypoints: LampWaypoints,
    *,
    accel_m_per_s2: float,
    sample_dt_s: float = 0.02,
    ds_m: float = 0.002,
    start_time_s: float = 0.0,
) -> LampPath:
    """Time a waypoint path: per-segment speed limits, bounded acceleration, at rest at every corner.

    Samples are ``sample_dt_s`` apart.

    The speed profile along arc length is the usual forward/backward pass (v² changes by at most
    2·a·ds per step), so on a straight run the lamp accelerates as late and brakes as late as allowed.
    """
    if not accel_m_per_s2 > 0:
        raise InputError(f"lamp acceleration must be > 0 m/s²; got {accel_m_per_s2}")
    pos = waypoints.positions_m
    seg_len = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    times: list[FloatArray] = []
    points: list[FloatArray] = []
    axes: list[FloatArray] = []
    t_end = start_time_s
    for first, last in _strokes(waypoints):
        lengths = seg_len[first:last]
        s_nodes = np.concatenate([[0.0], np.cumsum(lengths)])
        total = float(s_nodes[-1])
        if total <= 1e-9:
            continue
        n = max(2, int(np.ceil(total / ds_m)) + 1)
        s = np.linspace(0.0, total, n)
        seg = np.clip(np.searchsorted(s_nodes, s, side="right") - 1, 0, len(lengths) - 1)
        v_lim = waypoints.speed_m_per_s[first:last][seg]
        step = total / (n - 1)
        v = v_lim.astype(np.float64)  # a copy
        v[0] = v[-1] = 0.0
        two_a_ds = 2.0 * accel_m_per_s2 * step
        _speed_passes(v, float(two_a_ds))
        v_sum = v[1:] + v[:-1]
        # A step that starts and ends at rest (a stroke only one step long): half accelerating, half braking.
        dt = np.where(v_sum > 1e-9, 2.0 * step / np.maximum(v_sum, 1e-12), 2.0 * np.sqrt(step / accel_m_per_s2))
        t = t_end + np.concatenate([[0.0], np.cumsum(dt)])
        t_samples = np.arange(t[0], t[-1], sample_dt_s)
        t_samples = np.append(t_samples[t_samples < t[-1]], t[-1])  # arange may round onto or past its stop
        # Within each arc-length step the acceleration is constant: s = s_i + v_i·τ + a_i·τ²/2.
        i = np.clip(np.searchsorted(t, t_samples, side="right") - 1, 0, n - 2)
        a_i = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * step)
        tau = t_samples - t[i]
        s_samples = np.clip(s[i] + v[i] * tau + 0.5 * a_i[i] * tau * tau, s[i], s[i + 1])
        # Positions and axes along the stroke's polyline at those arc lengths.
        k = np.clip(np.searchsorted(s_nodes, s_samples, side="right") - 1, 0, len(lengths) - 1)
        f = (s_samples - s_nodes[k]) / np.maximum(lengths[k], 1e-12)
        i0 = first + k
        p = pos[i0] + f[:, None] * (pos[i0 + 1] - pos[i0])
        a = waypoints.axes[i0] + f[:, None] * (waypoints.axes[i0 + 1] - waypoints.axes[i0])
        if times:
            t_samples, p, a = t_samples[1:], p[1:], a[1:]  # the stroke starts where the last one stopped
        times.append(t_samples)
        points.append(p)
        axes.append(a)
        t_end = float(t[-1])
    if not times:
        raise InputError("the lamp path has zero length")
    return LampPath(times_s=np.concatenate(times), positions_m=np.concatenate(points), axes=np.concatenate(axes))
