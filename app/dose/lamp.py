"""The lamp model: measured radial irradiance profiles at reference distances, and their scaling.

The lamp frame has its origin at the centre of the emitting face and +z along the optical axis.
A profile E0(r) is the irradiance on a plane perpendicular to the axis at axial distance h0.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
from scipy.interpolate import PchipInterpolator

from app.dose.beam_kernel import perpendicular_grid
from app.exceptions import LampFileError

FloatArray = npt.NDArray[np.float64]
_LUT_SIZE = 8193


MAX_PROFILE_RADIUS_M = 1.0
"""A lamp profile's last radius at most [m]: hand-held UV lamps light ≤ 0.2 m at 0.3 m; a larger last
radius is a unit slip (mm) whose footprint would make the planner's dose tables gigabytes large."""
MIN_PROFILE_RADIUS_M = 0.001
"""A lamp profile's last radius at least [m]: a beam measured over less than a millimetre is not a profile."""
MAX_PROFILE_SPREAD = 4.0
"""Last radius over measuring height at most (a beam cone of ≤ 76° half-angle)."""
MAX_PROFILE_HEIGHT_M = 3.0
"""A profile's measuring distance at most [m]."""
MAX_IRRADIANCE_W_PER_M2 = 1e5
"""A measured irradiance at most (10 W/cm², a thousand times a strong UV-C lamp at 5 cm) [W/m²]."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class RadialProfile:
    """One measured profile: irradiance against radius on a plane perpendicular to the axis."""

    height_m: float
    """Axial distance from the emitting face to the measuring plane [m]."""
    radius_m: FloatArray
    """Radii of the measurements, strictly increasing, starting at 0 [m]. Shape (K,)."""
    irradiance_w_per_m2: FloatArray
    """Measured irradiance at each radius [W/m²]. Shape (K,)."""

    def __post_init__(self) -> None:
        r = np.asarray(self.radius_m, dtype=np.float64)
        e = np.asarray(self.irradiance_w_per_m2, dtype=np.float64)
        if r.ndim != 1 or e.shape != r.shape or r.size < 2:
            raise LampFileError(
                f"a lamp profile needs at least 2 (radius, irradiance) pairs of equal length; got {r.size} radii"
                f" and {e.size} irradiances"
            )
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(e))):
            raise LampFileError("a lamp profile holds a value that is not a finite number")
        if abs(r[0]) > 1e-12:
            raise LampFileError(f"a lamp profile must start at radius 0 m; it starts at {r[0]} m")
        if np.any(np.diff(r) <= 0):
            bad = int(np.argmax(np.diff(r) <= 0)) + 1
            raise LampFileError(f"lamp profile radii must increase strictly; radius {r[bad]} m follows {r[bad - 1]} m")
        if np.any(e < 0):
            raise LampFileError(f"irradiance must be ≥ 0; the profile holds {e.min()} W/m²")
        if np.any(e > MAX_IRRADIANCE_W_PER_M2):
            raise LampFileError(
                f"irradiance {e.max():g} W/m² is not allowed: a profile's values must lie in"
                f" [0, {MAX_IRRADIANCE_W_PER_M2:g}] W/m² (a unit slip?)"
            )
        if not (np.isfinite(self.height_m) and 0 < self.height_m <= MAX_PROFILE_HEIGHT_M):
            raise LampFileError(
                f"a profile's height {self.height_m} m is not allowed: it must lie in (0, {MAX_PROFILE_HEIGHT_M:g}] m"
            )
        if r[-1] < MIN_PROFILE_RADIUS_M:
            raise LampFileError(
                f"a lamp profile's last radius {r[-1]:g} m is not allowed: the radii must reach at least"
                f" {MIN_PROFILE_RADIUS_M:g} m (radii in km by mistake?)"
            )
        if r[-1] > MAX_PROFILE_RADIUS_M or r[-1] > MAX_PROFILE_SPREAD * self.height_m:
            raise LampFileError(
                f"a lamp profile's last radius {r[-1]:g} m (measured at {self.height_m:g} m) is not allowed: radii must"
                f" lie in [0, {min(MAX_PROFILE_RADIUS_M, MAX_PROFILE_SPREAD * self.height_m):g}] m (at most"
                f" {MAX_PROFILE_RADIUS_M:g} m and {MAX_PROFILE_SPREAD:g}× the height; radii in mm by mistake?)"
            )
        r = r.copy()
        r[0] = 0.0  # a start within 1e-12 m of 0 is 0 (a "-0.0" or a rounding in the file)
        r.setflags(write=False)
        e.setflags(write=False)
        object.__setattr__(self, "radius_m", r)
        object.__setattr__(self, "irradiance_w_per_m2", e)

    @property
    def max_radius_m(self) -> float:
        """The last measured radius [m]; the profile is zero beyond it."""
        return float(self.radius_m[-1])


@dataclasses.dataclass(frozen=True, kw_only=True)
class Lamp:
    """A lamp: one or more radial profiles, a wavelength, and an optional output decay curve."""

    name: str
    profiles: tuple[RadialProfile, ...]
    """Profiles at distinct heights, sorted by height."""
    wavelength_nm: float
    """Peak emission wavelength [nm]."""
    decay_time_s: FloatArray | None = None
    """Times of the output decay curve [s], increasing, or None for a constant output. Shape (J,)."""
    decay_factor: FloatArray | None = None
    """Relative output at each decay time (1.0 at t = 0). Shape (J,)."""

    def __post_init__(self) -> None:
        if not self.profiles:
            raise LampFileError(f"lamp '{self.name}' has no irradiance profile")
        profiles = tuple(sorted(self.profiles, key=lambda p: p.height_m))
        heights = [p.height_m for p in profiles]
        if len(set(heights)) != len(heights):
            raise LampFileError(f"lamp '{self.name}' has two profiles at the same height: {heights}")
        object.__setattr__(self, "profiles", profiles)
        if (self.decay_time_s is None) != (self.decay_factor is None):
            raise LampFileError("a decay curve needs both times and factors")
        if self.decay_time_s is not None and self.decay_factor is not None:
            t = np.asarray(self.decay_time_s, dtype=np.float64)
            f = np.asarray(self.decay_factor, dtype=np.float64)
            if t.shape != f.shape or t.size < 2 or np.any(np.diff(t) <= 0) or np.any(f < 0):
                raise LampFileError("a decay curve needs ≥ 2 points, increasing times and factors ≥ 0")
            object.__setattr__(self, "decay_time_s", t)
            object.__setattr__(self, "decay_factor", f)
        # PCHIP (monotone between the measured points, no overshoot) tabulated once on a fine uniform
        # radius grid: the compiled beam kernel looks it up linearly, which differs from the spline by
        # < 1e-6 of the peak (dr = r_max / 8192), far below the meter's ±4 %. The profile is zero
        # beyond its last radius (a step there, which the accumulator integrates exactly); zeros pad the end.
        luts = np.zeros((len(profiles), _LUT_SIZE + 2))
        inv_dr = np.empty(len(profiles))
        for i, prof in enumerate(profiles):
            radii = np.linspace(0.0, prof.max_radius_m, _LUT_SIZE)
            luts[i, :_LUT_SIZE] = np.maximum(PchipInterpolator(prof.radius_m, prof.irradiance_w_per_m2)(radii), 0.0)
            inv_dr[i] = (_LUT_SIZE - 1) / prof.max_radius_m
        heights = np.array([p.height_m for p in profiles])
        for arr in (luts, inv_dr, heights):
            arr.setflags(write=False)
        object.__setattr__(self, "_tables", (luts, inv_dr, heights))

    @property
    def beam_tables(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(look-up tables (P, L), inverse radius steps (P,) [1/m], profile heights (P,) [m]) for the kernel."""
        return self._tables  # type: ignore[attr-defined]

    def power_factor(self, time_s: npt.ArrayLike) -> FloatArray:
        """Relative lamp output at the given times since switch-on (1.0 without a decay curve)."""
        t = np.asarray(time_s, dtype=np.float64)
        if self.decay_time_s is None or self.decay_factor is None:
            return np.ones_like(t)
        return np.interp(t, self.decay_time_s, self.decay_factor)

    def footprint_radius_m(self, height_m: float) -> float:
        """Radius beyond which the perpendicular irradiance is zero at axial distance ``height_m`` [m]."""
        if len(self.profiles) == 1:
            p = self.profiles[0]
            return p.max_radius_m * height_m / p.height_m
        return max(p.max_radius_m * height_m / p.height_m for p in self.profiles)

    @property
    def cone_half_angle_rad(self) -> float:
        """Half-angle of the cone outside which the lamp puts no light [rad]."""
        return max(float(np.arctan2(p.max_radius_m, p.height_m)) for p in self.profiles)

    def perpendicular_irradiance_w_per_m2(self, radius_m: npt.ArrayLike, height_m: npt.ArrayLike) -> FloatArray:
        """Irradiance on a plane perpendicular to the axis, at radius r and axial distance h [W/m²].

        With one profile the beam's similarity gives E(r, h) = E0(r·h0/h)·(h0/h)². With several, each
        is scaled to h that way and the two nearest in height are blended linearly in h (outside the
        measured heights the nearest profile alone is scaled). Zero where h ≤ 0.
        """
        r, h = np.broadcast_arrays(np.asarray(radius_m, dtype=np.float64), np.asarray(height_m, dtype=np.float64))
        flat = perpendicular_grid(*self.beam_tables, np.ascontiguousarray(r).ravel(), np.ascontiguousarray(h).ravel())
        return flat.reshape(r.shape)

    def flux_on_plane_w(self, height_m: float | None = None, *, n_radii: int = 20001) -> float:
        """Radiant flux onto a perpendicular plane, Φ = ∫E dA [W] (height-invariant for one profile)."""
        h = self.profiles[0].height_m if height_m is None else height_m
        r = np.linspace(0.0, self.footprint_radius_m(h), n_radii)
        e = self.perpendicular_irradiance_w_per_m2(r, np.full_like(r, h))
        return float(np.trapezoid(2 * np.pi * r * e, r))
