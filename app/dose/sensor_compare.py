"""Model against measurement: each UV sensor's measured and predicted dose, their ratio, and the verdict."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import Occluder
from app.dose.lamp import Lamp
from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.lamp_path import LampPath

FloatArray = npt.NDArray[np.float64]


SENSOR_AREA_M2 = 1e-4
"""Area a sensor stands for in SurfaceSamples (a 1 cm² window; it only matters for area-weighted sums)."""


def sensor_surface(sensor_positions_m: npt.ArrayLike, normals: npt.ArrayLike | None = None) -> SurfaceSamples:
    """The sensors as surface samples, so a :class:`DoseAccumulator` predicts their dose live.

    Args:
        sensor_positions_m: Shape (N, 3) [m], world frame.
        normals: Sensor normals (N, 3); default +z (face up, towards a lamp above).
    """
    x = np.asarray(sensor_positions_m, dtype=np.float64).reshape(-1, 3)
    n = np.tile([0.0, 0.0, 1.0], (x.shape[0], 1)) if normals is None else np.asarray(normals, dtype=np.float64)
    return SurfaceSamples(points_m=x, normals=n, area_m2=np.full(x.shape[0], SENSOR_AREA_M2))


def predicted_sensor_dose_j_per_m2(
    lamp: Lamp,
    path: LampPath,
    sensor_positions_m: npt.ArrayLike,
    normals: npt.ArrayLike | None = None,
    *,
    occluder: Occluder | None = None,
    apply_decay: bool = False,
) -> FloatArray:
    """The dose model's prediction at each sensor for a lamp path (the same accumulator as the dose map).

    Args:
        lamp: The lamp model.
        path: Planned or executed lamp poses.
        sensor_positions_m: Shape (N, 3) [m], world frame.
        normals: Sensor normals (N, 3); default +z (face up).
        occluder: World model for shadows.
        apply_decay: Scale by the lamp's decay curve.

    Returns:
        Predicted dose, shape (N,) [J/m²].
    """
    acc = DoseAccumulator(lamp, sensor_surface(sensor_positions_m, normals), occluder=occluder, apply_decay=apply_decay)
    acc.add_path(path)
    return acc.dose_j_per_m2


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorComparison:
    """Measured against predicted dose at each sensor (sensors numbered 1..N in text, 0-based in arrays)."""

    measured_j_per_m2: FloatArray
    """Shape (N,) [J/m²]."""
    predicted_j_per_m2: FloatArray
    """Shape (N,) [J/m²]."""
    ratio: FloatArray
    """measured / predicted, shape (N,); nan where the prediction is 0."""
    required_j_per_m2: float
    """D_req [J/m²]."""
    below_required: npt.NDArray[np.bool_]
    """Sensors whose measured dose is below D_req, shape (N,)."""
    disagrees: npt.NDArray[np.bool_]
    """Sensors where |measured − predicted| > model_tolerance·predicted + model_tolerance_j_per_m2, shape (N,)."""
    model_tolerance: float
    """Relative part of the agreement expected of model and sensor."""
    model_tolerance_j_per_m2: float
    """Absolute part [J/m²]: a sensor's calibration offset (≤ 0.3 mW/cm²) integrates over its exposure (~0.8 s)."""
    positions_m: FloatArray | None = None
    """Sensor positions (N, 3) [m], if known."""

    @property
    def passed(self) -> bool:
        """Whether every sensor got at least D_req."""
        return not bool(np.any(self.below_required))

    @property
    def verdict(self) -> str:
        """One sentence for the report: which sensors are below D_req, and where the model disagrees."""
        n = self.measured_j_per_m2.shape[0]
        required_dose_j_per_m2 = self.required_j_per_m2
        if self.passed:
            text = (
                f"all {n} sensors reached D_req = {required_dose_j_per_m2:.1f} J/m²"
                f" (min {self.measured_j_per_m2.min():.1f} J/m²)"
            )
        else:
            low = np.flatnonzero(self.below_required)
            items = ", ".join(f"#{i + 1} {self.measured_j_per_m2[i]:.1f}" for i in low)
            text = f"{low.size} of {n} sensors below D_req = {required_dose_j_per_m2:.1f} J/m²: {items} J/m²"
        off = np.flatnonzero(self.disagrees)
        if off.size:
            items = ", ".join(f"#{i + 1} ×{self.ratio[i]:.2f}" for i in off)
            tol = f"{100 * self.model_tolerance:.0f} % + {self.model_tolerance_j_per_m2:g} J/m²"
            text += f"; measurement off the model by more than {tol} at {items}"
        return text

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dict for the run report (nan ratios become None)."""

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(float(x), 4)

        sensors = []
        for i in range(self.measured_j_per_m2.shape[0]):
            row: dict[str, object] = {
                "sensor": i + 1,
                "measured_j_per_m2": num(self.measured_j_per_m2[i]),
                "predicted_j_per_m2": num(self.predicted_j_per_m2[i]),
                "ratio": num(self.ratio[i]),
                "below_required": bool(self.below_required[i]),
                "disagrees_with_model": bool(self.disagrees[i]),
            }
            if self.positions_m is not None:
                row["position_m"] = [round(float(v), 4) for v in self.positions_m[i]]
            sensors.append(row)
        finite = self.ratio[np.isfinite(self.ratio)]
        return {
            "required_j_per_m2": self.required_j_per_m2,
            "passed": self.passed,
            "verdict": self.verdict,
            "model_tolerance": self.model_tolerance,
            "model_tolerance_j_per_m2": self.model_tolerance_j_per_m2,
            "ratio_min": num(finite.min()) if finite.size else None,
            "ratio_mean": num(finite.mean()) if finite.size else None,
            "ratio_max": num(finite.max()) if finite.size else None,
            "sensors": sensors,
        }


def compare_sensors(
    measured_j_per_m2: npt.ArrayLike,
    predicted_j_per_m2: npt.ArrayLike,
    required_j_per_m2: float,
    *,
    positions_m: npt.ArrayLike | None = None,
    model_tolerance: float = 0.15,
    model_tolerance_j_per_m2: float = 2.5,
) -> SensorComparison:
    """Compare each sensor's measured dose with the model's and with D_req.

    Args:
        measured_j_per_m2: From the sensor array, shape (N,) [J/m²].
        predicted_j_per_m2: From the dose model at the sensors' positions, shape (N,) [J/m²].
        required_j_per_m2: D_req [J/m²], > 0.
        positions_m: Sensor positions (N, 3) [m], carried into the report.
        model_tolerance: Relative part of the difference beyond which a sensor "disagrees" with the model.
        model_tolerance_j_per_m2: Absolute part of it [J/m²].

    Raises:
        InputError: Shapes differ, a dose is negative or not finite, or D_req ≤ 0.
    """
    m = np.array(measured_j_per_m2, dtype=np.float64).reshape(-1)
    p = np.array(predicted_j_per_m2, dtype=np.float64).reshape(-1)
    if m.shape != p.shape or m.size == 0:
        raise InputError(f"measured and predicted doses need one value per sensor; got {m.size} and {p.size}")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(p)) and m.min() >= 0 and p.min() >= 0):
        raise InputError("sensor doses must be finite numbers ≥ 0 J/m²")
    if not (required_j_per_m2 > 0 and math.isfinite(required_j_per_m2)):
        raise InputError(f"required dose {required_j_per_m2} J/m² is not allowed: it must be a number > 0")
    if not (model_tolerance >= 0 and model_tolerance_j_per_m2 >= 0):
        raise InputError(
            f"model tolerance {model_tolerance}, {model_tolerance_j_per_m2} J/m² is not allowed: both must be ≥ 0"
        )
    pos = None
    if positions_m is not None:
        pos = np.array(positions_m, dtype=np.float64)
        if pos.shape != (m.size, 3):
            raise InputError(f"sensor positions must have shape ({m.size}, 3); got {pos.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p > 0, m / p, np.nan)
    disagrees = np.abs(m - p) > model_tolerance * p + model_tolerance_j_per_m2
    for a in (m, p, ratio, disagrees):
        a.setflags(write=False)
    return SensorComparison(
        measured_j_per_m2=m,
        predicted_j_per_m2=p,
        ratio=ratio,
        required_j_per_m2=float(required_j_per_m2),
        below_required=m < required_j_per_m2,
        disagrees=disagrees,
        model_tolerance=float(model_tolerance),
        model_tolerance_j_per_m2=float(model_tolerance_j_per_m2),
        positions_m=pos,
    )
