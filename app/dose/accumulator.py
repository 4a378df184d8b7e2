"""Dose accumulator: integrates irradiance over time at surface samples from a stream of lamp poses.

The same accumulator computes the predicted map (fed the planned lamp path) and the executed map
(fed the lamp poses that forward kinematics gives from the robot's actual joint states).
"""

from __future__ import annotations

import itertools
import threading

import numpy as np
import numpy.typing as npt

from app.cancel import raise_if_cancelled
from app.dose.beam_kernel import accumulate, cone_candidates, lit_candidates, merge_starts, step_bounds_of
from app.dose.irradiance import FloatArray, Occluder, prepare_occluder
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.lamp_path import LampPath

_CHUNK = 24
_ALL_VISIBLE = np.zeros((0, 0), dtype=bool)
"""Sub-steps evaluated together: one candidate search per chunk, one (chunk × candidates) evaluation."""
_LEVER_M = 0.5
"""Lever arm used to turn an axis rotation into a footprint displacement when sub-stepping [m]."""
_STEADY = 0.1
"""Sample intervals are merged into one sub-step only while their motion differs from the first's by ≤ 10 %."""


class DoseAccumulator:
    """Accumulates dose [J/m²] at surface samples, ∫E·dt, exactly between consecutive lamp samples.

    Between two samples the lamp moves along a straight segment (axis interpolated); the interval is
    cut into sub-steps so the footprint moves at most ``max_step_m`` per sub-step, and each sub-step is
    integrated with the midpoint rule. Fast motion therefore cannot alias. Where the footprint's rim (the
    step to zero beyond the last measured radius) crosses a point within a sub-step, the kernel cuts the
    sub-step at the crossing, so the smooth part of the profile alone sets the step: 4 mm keeps the line
    integral within 0.05 % (tests/test_accumulator.py). Shadow edges are steps too and are not cut: a
    sub-step misplaces one by at most half a step of the lamp's path, which moves the shadow's edge on the
    surface by (Δ/2)·z_o/(h − z_o) for an occluder z_o above a surface h below the lamp; the voxel model
    (1 cm voxels) already places it only to (5 mm)·h/(h − z_o), 2.5·h/z_o times more at Δ = 4 mm.
    """

    def __init__(
        self,
        lamp: Lamp,
        surface: SurfaceSamples,
        *,
        occluder: Occluder | None = None,
        apply_decay: bool = False,
        max_step_m: float = 0.004,
        initial_dose_j_per_m2: FloatArray | None = None,
    ) -> None:
        """Create an empty accumulator.

        Args:
            lamp: The lamp model.
            surface: Where dose is accumulated.
            occluder: World model ray caster; shadowed points get nothing from a lamp pose.
            apply_decay: Scale the output by the lamp's measured decay, ``lamp.power_factor(t)``, with
                t the sample time [s] since switch-on.
            max_step_m: Largest footprint displacement per integration sub-step [m].
            initial_dose_j_per_m2: Dose already delivered (e.g. by an earlier run), shape (N,); zero by default.
        """
        if not max_step_m > 0:
            raise InputError(f"max_step_m must be > 0 m; got {max_step_m}")
        self.lamp = lamp
        self.surface = surface
        self.occluder = occluder
        self.apply_decay = apply_decay
        self.max_step_m = float(max_step_m)
        # Internally the samples are kept in a spatial order (1 cm bins, row by row) so that the points
        # under one footprint sit together in memory; unordered clouds otherwise run ~2x slower.
        key = np.floor(surface.points_m[:, :2] / 0.01).astype(np.int64)
        self._order = np.lexsort((key[:, 0], key[:, 1]))
        self._points = np.ascontiguousarray(surface.points_m[self._order])
        self._normals = np.ascontiguousarray(surface.normals[self._order])
        self._dose = np.zeros(surface.count)
        if initial_dose_j_per_m2 is not None:
            start = np.asarray(initial_dose_j_per_m2, dtype=np.float64).reshape(-1)
            if start.shape != self._dose.shape or np.any(~np.isfinite(start)) or np.any(start < 0):
                raise InputError(f"initial dose must be {surface.count} finite values ≥ 0 J/m²")
            self._dose[:] = start[self._order]
        self._last: tuple[float, FloatArray, FloatArray, bool] | None = None
        self._lock = threading.Lock()
        self._prepared = False
        self._tan_cone = float(np.tan(min(lamp.cone_half_angle_rad, np.deg2rad(89.0))))
        self.samples_integrated = 0

    @property
    def dose_j_per_m2(self) -> FloatArray:
        """A copy of the accumulated dose at each sample [J/m²], shape (N,)."""
        with self._lock:
            out = np.empty_like(self._dose)
            out[self._order] = self._dose
            return out

    def parts(self, n: int) -> list[DoseAccumulator]:
        """Accumulators over n contiguous blocks of this one's samples (in its spatial order) that add into it.

        Each part holds views of this accumulator's arrays: a path added to every part adds it here, each
        sample's dose summed in the very order the whole accumulator sums it (its sub-steps and chunks do
        not depend on the other samples, nor its shadow tests — an occluder's memory is per sample), so the
        parts may run on different threads and give this accumulator's map bit for bit. An occluder's
        per-point tables are made for all the samples first (once, not by each part).
        """
        if n < 1:
            raise InputError(f"need at least one part; got {n}")
        self._prepare_occluder()
        bounds = np.linspace(0, self._points.shape[0], n + 1).round().astype(np.intp)
        out = []
        for lo, hi in itertools.pairwise(bounds.tolist()):
            part = object.__new__(DoseAccumulator)
            part.__dict__.update(self.__dict__)
            part._points, part._normals, part._dose = self._points[lo:hi], self._normals[lo:hi], self._dose[lo:hi]
            part._order = np.arange(hi - lo)
            part._last, part._lock, part.samples_integrated = None, threading.Lock(), 0
            out.append(part)
        return out

    def _prepare_occluder(self) -> None:
        """Once: an occluder that keeps per-point tables makes them for all the samples at once."""
        if self.occluder is not None and not self._prepared:
            prepare_occluder(self.occluder, self._points)
            self._prepared = True

    def reset(self) -> None:
        """Forget all dose and the last sample."""
        with self._lock:
            self._dose[:] = 0.0
            self._last = None
            self.samples_integrated = 0

    def break_stream(self) -> None:
        """Start a new stream: the next sample is not joined to the previous one (e.g. after a gap)."""
        self._last = None

    def add_path(self, path: LampPath) -> None:
        """Integrate a whole lamp path as a new stream."""
        self.break_stream()
        self.add_samples(path.times_s, path.positions_m, path.axes, path.lamp_on)

    def add_samples(
        self,
        times_s: npt.ArrayLike,
        positions_m: npt.ArrayLike,
        axes: npt.ArrayLike,
        lamp_on: npt.ArrayLike | None = None,
    ) -> None:
        """Append samples to the stream and integrate every interval they close.

        Args:
            times_s: Shape (T,) [s], non-decreasing and after the previous sample.
            positions_m: Shape (T, 3) [m].
            axes: Shape (T, 3), unit optical axes.
            lamp_on: Shape (T,): whether the lamp emits over [t_k, t_k+1); None means on.
        """
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
        a = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
        on = np.ones(t.shape, bool) if lamp_on is None else np.asarray(lamp_on, dtype=bool).reshape(-1)
        if not (t.shape[0] == p.shape[0] == a.shape[0] == on.shape[0]):
            raise InputError(
                f"times, positions, axes, lamp_on differ in length: {t.size}, {len(p)}, {len(a)}, {on.size}"
            )
        if t.size == 0:
            return
        bad = ~(np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(a), axis=1))
        if np.any(bad):
            k = int(np.argmax(bad))
            raise InputError(
                f"lamp sample {k} is not a finite pose (position {p[k].tolist()} m, axis {a[k].tolist()}); every"
                " position and axis must be finite numbers — nothing of this batch was integrated"
            )
        norm = np.linalg.norm(a, axis=1)
        if np.any(norm < 1e-9):
            k = int(np.argmax(norm < 1e-9))
            raise InputError(
                f"lamp sample {k} has a zero axis {a[k].tolist()}; the optical axis must be a non-zero vector"
            )
        a = a / norm[:, None]
        if self._last is not None:
            lt, lp, la, lon = self._last
            t = np.concatenate([[lt], t])
            p = np.vstack([lp, p])
            a = np.vstack([la, a])
            on = np.concatenate([[lon], on])
        if np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
            k = int(np.argmax(~np.isfinite(t) | np.concatenate([[False], np.diff(t) < 0])))
            raise InputError(
                f"lamp sample times must be finite and must not decrease; got {t[k]} s after {t[max(k - 1, 0)]} s"
                " — nothing of this batch was integrated"
            )
        self._last = (float(t[-1]), p[-1].copy(), a[-1].copy(), bool(on[-1]))
        if t.size < 2:
            return
        self._integrate(t, p, a, on)
        self.samples_integrated += t.size - 1

    def _integrate(self, t: FloatArray, p: FloatArray, a: FloatArray, on: npt.NDArray[np.bool_]) -> None:
        dt = np.diff(t)
        live = on[:-1] & (dt > 0)
        if not np.any(live):
            return
        idx = np.flatnonzero(live)
        t0, dt, p0, p1, a0, a1 = t[idx], dt[idx], p[idx], p[idx + 1], a[idx], a[idx + 1]
        move = np.linalg.norm(p1 - p0, axis=1) + _LEVER_M * np.linalg.norm(a1 - a0, axis=1)
        # Dense samples of a steady motion (a 100 Hz stream moves the lamp ~2 mm per sample) are merged into
        # sub-steps of up to max_step_m; each merged sub-step is taken at the time-weighted centroid of its
        # piecewise-linear path, so the midpoint rule's error stays second order in the step.
        rate = np.hstack([p1 - p0, _LEVER_M * (a1 - a0)]) / dt[:, None]
        joined = np.concatenate([[False], np.diff(idx) == 1])
        gs = np.flatnonzero(merge_starts(move, rate, joined, self.max_step_m, _STEADY))
        ge = np.concatenate([gs[1:], [idx.size]]) - 1
        g_dt = np.add.reduceat(dt, gs)
        g_p0, g_p1, g_a0, g_a1 = p0[gs], p1[ge], a0[gs], a1[ge]
        g_move = np.add.reduceat(move, gs)
        n_sub = np.maximum(1, np.ceil(g_move / self.max_step_m - 1e-9)).astype(np.intp)
        seg = np.repeat(np.arange(n_sub.size), n_sub)
        first = np.cumsum(n_sub) - n_sub
        frac = (np.arange(seg.size) - first[seg] + 0.5) / n_sub[seg]
        pos = g_p0[seg] + frac[:, None] * (g_p1[seg] - g_p0[seg])
        ax = g_a0[seg] + frac[:, None] * (g_a1[seg] - g_a0[seg])
        one = n_sub[seg] == 1  # a merged (or single) sample interval: its time-weighted centroid
        pos[one] = (np.add.reduceat(dt[:, None] * (p0 + p1), gs) / (2 * g_dt[:, None]))[seg[one]]
        ax[one] = np.add.reduceat(dt[:, None] * (a0 + a1), gs)[seg[one]]
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        step = (g_p1 - g_p0)[seg] / n_sub[seg, None]
        axis_step = (g_a1 - g_a0)[seg] / n_sub[seg, None]
        w = g_dt[seg] / n_sub[seg]
        if self.apply_decay:
            w = w * self.lamp.power_factor(t0[gs][seg] + frac * g_dt[seg])
            w[one] = np.add.reduceat(dt * self.lamp.power_factor(t0 + dt / 2), gs)[seg[one]]
        for start in range(0, seg.size, _CHUNK):
            raise_if_cancelled()  # a plan computed ahead of the click whose request changed stops here
            sl = slice(start, start + _CHUNK)
            self._add_chunk(pos[sl], ax[sl], step[sl], axis_step[sl], w[sl])

    def _add_chunk(
        self, pos: FloatArray, ax: FloatArray, step: FloatArray, axis_step: FloatArray, w_s: FloatArray
    ) -> None:
        """Add the dose of a few neighbouring sub-steps; only points inside their light cones are evaluated."""
        centre = pos.mean(axis=0)
        mean_axis = ax.mean(axis=0)
        mean_axis /= np.linalg.norm(mean_axis)
        # Spread of the poses over the whole sub-steps (their middles ± half a step).
        spread_m = float(np.max(np.linalg.norm(pos - centre, axis=1) + 0.5 * np.linalg.norm(step, axis=1)))
        turn_rad = np.arccos(np.clip(ax @ mean_axis, -1.0, 1.0)) + 0.5 * np.linalg.norm(axis_step, axis=1)
        tan_cone = float(np.tan(min(np.arctan(self._tan_cone) + float(np.max(turn_rad)), 1.55)))
        points = self._points
        cand = cone_candidates(centre, mean_axis, tan_cone, spread_m, points)
        if cand.size == 0:
            return
        args = (np.ascontiguousarray(pos), np.ascontiguousarray(ax), np.ascontiguousarray(step),
                np.ascontiguousarray(axis_step), w_s)  # fmt: skip
        visible = _ALL_VISIBLE
        if self.occluder is not None:
            self._prepare_occluder()
            # Shadow tests only for the points a footprint reaches (the kernel adds nothing to the others).
            bounds = step_bounds_of(args[2], args[3])
            cand = lit_candidates(*self.lamp.beam_tables, args[0], args[1], bounds, points, cand)
            if cand.size == 0:
                return
            visible = self.occluder.visible(args[0], points[cand])
        with self._lock:
            accumulate(*self.lamp.beam_tables, *args, points, self._normals, cand, visible, self._dose)
