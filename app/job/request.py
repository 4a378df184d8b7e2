"""What the supervisor asks for, and the one place the required dose is resolved from it."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from app.dose.lamp import Lamp
from app.dose.pathogens import Pathogen, check_k, dose_for_reduction, find_pathogen
from app.exceptions import InputError
from app.formats.lamp_files import SEED_LAMP
from app.planning.coverage import CoverageParams, SpeedRule

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobRequest:
    """What the supervisor asked for."""

    corners_world_m: FloatArray
    """Region corners in the world (= base at start) frame, in order around the boundary, shape (P, 3) [m]."""
    reduction_percent: float
    """Disinfection rate, e.g. 99.9 [%]."""
    k_m2_per_j: float | None = None
    """Custom rate constant [m²/J]; otherwise the pathogen's."""
    pathogen: str | None = None
    lamp: str = SEED_LAMP
    """A built-in lamp's name or a lamp file (.csv profile, .ies)."""
    height_m: float = CoverageParams.height_m
    """Working distance from the lamp's face to the surface [m] (the coverage planner's default)."""
    speed_rule: SpeedRule = CoverageParams.speed_rule
    safety_margin: float = CoverageParams.safety_margin
    """The planned minimum dose is D_req times this (≥ 1)."""
    cell_m: float = 0.005
    """Dose grid cell size [m]."""
    base_pose_xy_yaw: tuple[float, float, float] | None = None
    """Base pose chosen by hand (x [m], y [m], yaw [rad]); None lets the planner place the base."""
    use_robot: bool = True
    """Plan and execute on the (simulated) Fetch; False flies the lamp path directly (no arm)."""
    drive_along: bool = True
    """With the planner placing the base: sweep long tables with the base driving each lane (one lane layout,
    one or two sides); False: cover the region part by part, one base pose each."""
    lamp_decay: bool = False
    """Apply the lamp's measured output decay over the job."""
    adaptive_speed: bool = False
    """Slow the motion as the lamp fades so the dose stays ≥ D_req."""
    lag_compensation: bool = True
    """Command each pose the controller's lag τ ahead (feed-forward), so the actual motion follows the plan;
    False commands the plan as is (the seed paper's robot, whose lane ends the lag overdosed)."""
    real_surface_dose: bool = True
    """Also accumulate dose on the real surface points (cloud) with occlusion, when a scene exists."""
    shadow_passes: bool = True
    """Plan tilted passes for the real-surface points the lanes leave in shadow (docs/world.md); False plans the
    lanes only, faster, and the shadowed points stay below D_req in the verdict."""
    paper_lane_spacing_m: float | None = None
    """With the paper's speed rule: lanes this far apart [m] (None: one kernel row, 11 cm)."""

    def __post_init__(self) -> None:
        if (self.k_m2_per_j is None) == (self.pathogen is None):
            raise InputError("give either a pathogen or a custom k (m²/J), not both and not neither")
        if self.k_m2_per_j is not None:
            check_k(self.k_m2_per_j)
        if not 0.001 <= self.cell_m <= 0.05:
            raise InputError(f"cell size {self.cell_m} m is not allowed: use 0.001 … 0.05 m")
        if self.base_pose_xy_yaw is not None and not (
            len(self.base_pose_xy_yaw) == 3 and all(math.isfinite(float(v)) for v in self.base_pose_xy_yaw)
        ):  # a NaN there kept the arm solver iterating for minutes
            raise InputError(f"base pose {tuple(self.base_pose_xy_yaw)} must be three finite numbers (x, y, yaw)")
        object.__setattr__(self, "corners_world_m", np.asarray(self.corners_world_m, dtype=np.float64))

    def coverage_params(self) -> CoverageParams:
        """The coverage planner's knobs this request sets."""
        return CoverageParams(
            height_m=self.height_m, speed_rule=self.speed_rule, safety_margin=self.safety_margin,
            paper_lane_spacing_m=self.paper_lane_spacing_m,
        )  # fmt: skip


class ResolvedDose(NamedTuple):
    """The pathogen (None for a custom k), its rate constant, the required dose, and the lamp's warnings."""

    pathogen: Pathogen | None
    k_m2_per_j: float
    """[m²/J]"""
    required_dose_j_per_m2: float
    """D_req = −ln(S)/k [J/m²]."""
    warnings: list[str]


def resolve_required_dose(
    *, pathogen: str | None, k_m2_per_j: float | None, reduction_percent: float, lamp: Lamp
) -> ResolvedDose:
    """The required dose of a pathogen (looked up for the lamp's wavelength) or a custom k, at a reduction.

    ``uvbot dose`` and every plan resolve the dose here.

    Raises:
        InputError: Both or neither of pathogen and k, an unknown pathogen, k or the reduction out of range.
    """
    if (k_m2_per_j is None) == (pathogen is None):
        raise InputError("give either a pathogen or a custom k (m²/J), not both and not neither")
    found = None
    warnings: list[str] = []
    if pathogen is not None:
        found = find_pathogen(pathogen, lamp_wavelength_nm=lamp.wavelength_nm)
        k = found.k_m2_per_j
        warnings += found.warnings_for(lamp.wavelength_nm)
    else:
        k = check_k(k_m2_per_j)
    return ResolvedDose(found, k, dose_for_reduction(k, reduction_percent), warnings)


def resolve_dose(request: JobRequest, lamp: Lamp) -> ResolvedDose:
    """(pathogen, k [m²/J], D_req [J/m²], warnings) for a request."""
    return resolve_required_dose(
        pathogen=request.pathogen, k_m2_per_j=request.k_m2_per_j, reduction_percent=request.reduction_percent, lamp=lamp
    )
