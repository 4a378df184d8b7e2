"""Lane ends that brake on the surface: the dose a lane's arrival (or departure) leaves near its stop point.

A drive-along lane need not run up beyond the region's end: the base brakes on the lane's line, and while
it brakes the lamp lingers, so the points near the stop get more dose per metre than the middle of the lane.
For a lane driven at speed v that brakes at a to rest at its stop point (p = 0), the lamp's time per metre at
p < 0 is max(1/v, 1/sqrt(2·a·(−p))); the dose at a point q from the stop is
D(q, y) = ∫ E(q − p, y) dt(p), with the time spent in each 2 mm cell of the path exact (t(p) = time left to the
stop). A departure from rest is the same profile mirrored, so every lane end of a boustrophedon gets D once
per lane. The stop offset of the lanes is then the least one whose end strip still gets ≥ the target
everywhere; the lamp's sidestep between lanes, on at the ends, only adds dose and is not counted.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

from app.dose.irradiance import irradiance_square_to_plane_w_per_m2
from app.dose.lamp import Lamp

FloatArray = npt.NDArray[np.float64]


def _time_to_stop_s(p_m: FloatArray, speed_m_per_s: float, accel_m_per_s2: float) -> FloatArray:
    """Time the lamp still needs from p (≤ 0, before the stop) to rest at 0, at v then braking at a [s]."""
    brake_m = speed_m_per_s**2 / (2 * accel_m_per_s2)
    d = np.maximum(-p_m, 0.0)
    return np.where(
        d <= brake_m,
        np.sqrt(2 * d / accel_m_per_s2),
        speed_m_per_s / accel_m_per_s2 + (d - brake_m) / speed_m_per_s,
    )


EDGE_STRIP_M = 0.02
"""The end strip that must get the full target: the footprint's core radius (E falls to a quarter of its peak
4 cm off the axis for the seed lamp at 0.3 m) [m]."""
TAIL_TOLERANCE = 0.03
"""Points deeper than the end strip may fall this fraction short of the target in this model [-]."""


class EndModel:
    """The lamp's irradiance on a grid around it, and lane-end doses from it (one lamp, one height)."""

    def __init__(self, lamp: Lamp, height_m: float, *, uncredited_s: float = 0.0, step_m: float = 0.002) -> None:
        """Sample the irradiance of ``lamp`` at ``height_m`` square to the plane on a ``step_m`` grid.

        Args:
            lamp: The lamp.
            height_m: Working height [m].
            uncredited_s: The last this many seconds before each stop (and first after each start) are not
                counted: the lamp may leave the lane's line then (a lane change that starts before the base
                stops, a lagging controller that stops short) [s].
            step_m: Grid step [m].
        """
        self.uncredited_s = uncredited_s
        self.step_m = step_m
        self.radius_m = lamp.footprint_radius_m(height_m)
        self.k = int(np.ceil(self.radius_m / step_m)) + 1
        self.x_m = np.arange(-self.k, self.k + 1) * step_m
        xx, yy = np.meshgrid(self.x_m, self.x_m, indexing="ij")
        self.e_w_per_m2 = irradiance_square_to_plane_w_per_m2(lamp, height_m, xx, yy)
        self._mirrored = bool(np.array_equal(self.e_w_per_m2, self.e_w_per_m2[:, ::-1]))
        """The footprint is the same on both sides of the lane (a round lamp): half its columns give the rest."""
        self._profiles: dict[tuple[float, float], tuple[FloatArray, FloatArray]] = {}

    def profile(self, speed_m_per_s: float, accel_m_per_s2: float) -> tuple[FloatArray, FloatArray]:
        """Dose near one lane's stop from its arrival at ``speed_m_per_s``, braking at ``accel_m_per_s2``.

        Returns:
            (q [m]: along the lane from the stop, negative before it, ending at the footprint's reach past
            the stop; D[q, y] [J/m²] at y = ``x_m`` across the lane), q from where the dose is steady (G(y)/v).
        """
        key = (round(speed_m_per_s, 6), accel_m_per_s2)
        if key in self._profiles:
            return self._profiles[key]
        step, k = self.step_m, self.k
        brake_m = speed_m_per_s**2 / (2 * accel_m_per_s2)
        m = int(np.ceil((brake_m + 2 * self.radius_m) / step)) + 2
        p = np.arange(-m, 1) * step  # lamp positions, ascending, the stop last
        lo = np.asarray(np.minimum(p + step / 2, 0.0), dtype=np.float64)
        hi = np.asarray(p - step / 2, dtype=np.float64)
        t_hi = np.maximum(_time_to_stop_s(hi, speed_m_per_s, accel_m_per_s2), self.uncredited_s)
        dt = t_hi - np.maximum(_time_to_stop_s(lo, speed_m_per_s, accel_m_per_s2), self.uncredited_s)
        # out[j] at q = p[0] + x[0] + j·step: every column convolved with dt at once by numpy's FFT (one column at a
        # time, np.convolve took 0.14 s of a plan; scipy.signal costs a second to import); a mirrored footprint's
        # columns past the lane's line are those before it, so are their convolutions
        columns = self.e_w_per_m2[:, : k + 1] if self._mirrored else self.e_w_per_m2
        n_full = dt.size + columns.shape[0] - 1
        n_fft = 1 << (n_full - 1).bit_length()
        spectrum = np.fft.rfft(dt, n_fft)[:, None] * np.fft.rfft(columns, n_fft, axis=0)
        full = np.fft.irfft(spectrum, n_fft, axis=0)[:n_full]
        if self._mirrored:
            full = np.hstack([full, full[:, -2::-1]])
        q = p[0] + self.x_m[0] + np.arange(full.shape[0]) * step
        valid = slice(2 * k, m + 2 * k + 1)  # every lamp position within the footprint of q is in p
        out = (q[valid], np.maximum(full[valid], 0.0))
        self._profiles[key] = out
        return out

    def stop_offset_m(
        self,
        lane_offsets_m: npt.ArrayLike,
        speeds_m_per_s: npt.ArrayLike,
        accel_m_per_s2: float,
        y_m: npt.ArrayLike,
        target_dose_j_per_m2: float,
    ) -> float | None:
        """The least stop offset beyond the region's end (negative: inside it) keeping its end strip ≥ the target.

        Args:
            lane_offsets_m: The lanes' positions across the region [m].
            speeds_m_per_s: Their speeds [m/s].
            accel_m_per_s2: The braking (and run-up) acceleration [m/s²].
            y_m: Points across the region where the dose must hold [m].
            target_dose_j_per_m2: The dose every point must get [J/m²].

        Returns:
            The offset t [m]: every lane stops t beyond the region's end; None when even far from the ends
            the lanes fall short (their speeds are too high).
        """
        offsets = np.asarray(lane_offsets_m, dtype=np.float64).reshape(-1)
        speeds = np.asarray(speeds_m_per_s, dtype=np.float64).reshape(-1)
        y = np.asarray(y_m, dtype=np.float64).reshape(-1)
        total: FloatArray | None = None
        q_ref: FloatArray | None = None
        for off, v in zip(offsets, speeds, strict=True):
            q, d = self.profile(float(v), accel_m_per_s2)
            f = (y - off - self.x_m[0]) / self.step_m  # D(q, y − offset): linear in y between grid columns
            i0 = np.floor(f).astype(np.intp)
            w = f - i0
            inside = np.flatnonzero((i0 >= 0) & (i0 < self.x_m.size - 1))  # the points in this lane's footprint
            i0, w = i0[inside], w[inside]
            lit = d[:, i0] * (1 - w) + d[:, i0 + 1] * w  # the lane's dose on those points (0 on the others)
            if total is None or q_ref is None:
                q_ref, total = q, np.zeros((q.size, y.size))
                total[:, inside] = lit
            else:  # every speed's q grid ends at the same q: keep the q both reach
                n = min(q_ref.size, q.size)
                q_ref, total = q_ref[-n:], total[-n:]  # (adding the lane's 0 elsewhere would change nothing)
                total[:, inside] += lit[-n:]
        if total is None or q_ref is None:
            return None
        low = total.min(axis=1)
        # The strip within EDGE_STRIP_M of the region's end must get the target; deeper points, which only miss
        # the footprint's faint tail beyond the stop, may fall TAIL_TOLERANCE short (the plan's dose check on
        # the whole region has the last word).
        w = max(1, round(EDGE_STRIP_M / self.step_m))
        # strip[i] = min(low[max(0, i − w) : i + 1]): the least over a window of w + 1 ending at i
        strip = sliding_window_view(np.concatenate([np.full(w, np.inf), low]), w + 1).min(axis=1)
        deep = np.minimum.accumulate(low) >= (1 - TAIL_TOLERANCE) * target_dose_j_per_m2
        ok = np.flatnonzero((strip >= target_dose_j_per_m2) & deep)
        if ok.size == 0:
            return None
        return float(-q_ref[int(ok[-1])])
