"""Dose statistics over a region and the pass/fail verdict: every cell a lamp can light must reach the required dose."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Verdict:
    """What a dose map says about the region."""

    required_dose_j_per_m2: float
    min_dose_j_per_m2: float
    mean_dose_j_per_m2: float
    """Area-weighted mean over the region [J/m²]."""
    max_dose_j_per_m2: float
    coverage_fraction: float
    """Fraction of the region's area at or above the required dose."""
    under_dosed: npt.NDArray[np.bool_]
    """Samples of the region below the required dose, shape (N,) over all samples."""
    failing_area_m2: float
    uniformity: float
    """max/min over the region (inf when some cell got nothing)."""
    unreachable: npt.NDArray[np.bool_] | None = None
    """Samples of the region no reachable lamp pose lights, shape (N,): reported, not failed (None: none)."""
    unreachable_area_m2: float = 0.0

    @property
    def passed(self) -> bool:
        """True only when every cell of the region reached the required dose."""
        return not bool(np.any(self.under_dosed))

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (without the per-cell mask)."""
        return {
            "min_dose_j_per_m2": self.min_dose_j_per_m2,
            "mean_dose_j_per_m2": self.mean_dose_j_per_m2,
            "max_dose_j_per_m2": self.max_dose_j_per_m2,
            "coverage_fraction": self.coverage_fraction,
            "failing_area_m2": self.failing_area_m2,
            "uniformity_max_over_min": None if not np.isfinite(self.uniformity) else self.uniformity,
            "under_dosed_cells": int(self.under_dosed.sum()),
            "below_required_reachable_cells": int(self.under_dosed.sum()),
            "unreachable_by_light_cells": 0 if self.unreachable is None else int(self.unreachable.sum()),
            "unreachable_by_light_area_m2": self.unreachable_area_m2,
            "verdict": "pass" if self.passed else "fail",
        }


def judge(surface: SurfaceSamples, dose_j_per_m2: FloatArray, required_dose_j_per_m2: float) -> Verdict:
    """Statistics of ``dose_j_per_m2`` over the region's samples and the verdict against D_req."""
    d = np.asarray(dose_j_per_m2, dtype=np.float64).reshape(-1)
    if d.shape[0] != surface.count:
        raise InputError(f"dose map has {d.shape[0]} values for {surface.count} surface samples")
    region = surface.region_mask
    if not np.any(region):
        raise InputError("the region holds no surface samples")
    # Samples no lamp pose can light are reported apart (area, where); the statistics and the pass/fail
    # verdict are over the rest: dosed ≥ D_req, or below it though reachable (a plan failure).
    lost = np.zeros_like(region) if surface.unreachable is None else surface.unreachable & region
    mask = region & ~lost if np.any(region & ~lost) else region
    dr, area = d[mask], surface.area_m2[mask]
    under = np.zeros_like(mask)
    under[mask] = dr < required_dose_j_per_m2
    dmin, dmax = float(dr.min()), float(dr.max())
    return Verdict(
        required_dose_j_per_m2=float(required_dose_j_per_m2),
        min_dose_j_per_m2=dmin,
        mean_dose_j_per_m2=float(np.sum(dr * area) / np.sum(area)),
        max_dose_j_per_m2=dmax,
        coverage_fraction=float(np.sum(area[dr >= required_dose_j_per_m2]) / np.sum(area)),
        under_dosed=under,
        failing_area_m2=float(np.sum(area[dr < required_dose_j_per_m2])),
        uniformity=dmax / dmin if dmin > 0 else float("inf"),
        unreachable=lost if np.any(lost) else None,
        unreachable_area_m2=float(np.sum(surface.area_m2[lost])),
    )
