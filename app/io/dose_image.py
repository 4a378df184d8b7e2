"""Dose map → RGBA image: a pure colour mapping of the dose numbers the core computed (no physics here).

Used by the web app's heat map and by the report's PNG, so both show the same picture.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import numpy.typing as npt
from PIL import Image

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError

_STOPS_RGB = np.array(
    [  # viridis at 0, 1/6, …, 1: perceptually uniform and readable by colour-blind supervisors
        [68, 1, 84],
        [65, 68, 135],
        [42, 120, 142],
        [34, 168, 132],
        [122, 209, 81],
        [189, 223, 38],
        [253, 231, 37],
    ],
    dtype=np.float64,
)
UNDER_DOSE_RGB = (230, 30, 60)
"""Hatch colour over region cells below the required dose."""
SCALE_MAX_FACTOR = 2.0
"""The colour scale runs from 0 to this × D_req, so D_req sits at its middle."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class HeatmapStyle:
    """How dose numbers become colours."""

    required_dose_j_per_m2: float
    """D_req [J/m²]: the scale's midpoint; region cells below it are hatched."""
    min_alpha: float = 0.15
    """Opacity of a region cell with zero dose (opacity rises linearly with dose up to D_req)."""
    max_alpha: float = 0.9
    """Opacity at and above D_req."""
    outside_alpha_factor: float = 0.35
    """Cells outside the region (the spill-over margin) are drawn fainter by this factor."""
    hatch_period_px: int = 4
    """Period of the diagonal hatch over under-dosed cells [cells]."""

    def __post_init__(self) -> None:
        """Validate the fields."""
        if not (np.isfinite(self.required_dose_j_per_m2) and self.required_dose_j_per_m2 > 0):
            raise InputError(f"required dose must be > 0 J/m²; got {self.required_dose_j_per_m2}")
        if not 0.0 <= self.min_alpha <= self.max_alpha <= 1.0:
            raise InputError(f"need 0 ≤ min_alpha ≤ max_alpha ≤ 1; got {self.min_alpha}, {self.max_alpha}")
        if self.hatch_period_px < 2:
            raise InputError(f"hatch period must be ≥ 2 cells; got {self.hatch_period_px}")

    @property
    def scale_max_j_per_m2(self) -> float:
        """Top of the colour scale [J/m²]."""
        return SCALE_MAX_FACTOR * self.required_dose_j_per_m2


def colormap_rgb(fraction: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Scale position in [0, 1] (clipped) → RGB (…, 3) uint8 by piecewise-linear viridis."""
    f = np.clip(np.asarray(fraction, dtype=np.float64), 0.0, 1.0) * (len(_STOPS_RGB) - 1)
    i = np.minimum(f.astype(np.intp), len(_STOPS_RGB) - 2)
    w = (f - i)[..., None]
    return np.round(_STOPS_RGB[i] * (1 - w) + _STOPS_RGB[i + 1] * w).astype(np.uint8)


def dose_to_rgba(
    dose_j_per_m2: npt.ArrayLike, inside: npt.ArrayLike, style: HeatmapStyle, *, rows_cols: tuple[int, int]
) -> npt.NDArray[np.uint8]:
    """Grid dose [J/m²] → RGBA image (rows, cols, 4), row 0 = grid row 0 (smallest v).

    Colour: position on the 0…2·D_req scale; alpha: rises linearly with dose up to D_req (as in the
    paper's display); region cells below D_req carry a diagonal hatch; cells outside the region are fainter.
    """
    rows, cols = rows_cols
    d = np.asarray(dose_j_per_m2, dtype=np.float64).reshape(rows, cols)
    ins = np.asarray(inside, dtype=bool).reshape(rows, cols)
    rgba = np.empty((rows, cols, 4), dtype=np.uint8)
    rgba[..., :3] = colormap_rgb(d / style.scale_max_j_per_m2)
    level = np.clip(d / style.required_dose_j_per_m2, 0.0, 1.0)
    alpha = style.min_alpha + (style.max_alpha - style.min_alpha) * level
    alpha = np.where(ins, alpha, alpha * style.outside_alpha_factor)
    rr, cc = np.mgrid[0:rows, 0:cols]
    hatch = ins & (d < style.required_dose_j_per_m2) & ((rr + cc) % style.hatch_period_px == 0)
    rgba[hatch, :3] = UNDER_DOSE_RGB
    alpha = np.where(hatch, style.max_alpha, alpha)
    rgba[..., 3] = np.round(alpha * 255).astype(np.uint8)
    return rgba


def grid_image(samples: SurfaceSamples, dose_j_per_m2: npt.ArrayLike, style: HeatmapStyle) -> npt.NDArray[np.uint8]:
    """A plane-grid dose map as an image oriented for a texture: top row = largest v (image y up = grid +v).

    Raises:
        InputError: the samples are not a plane grid, or the dose has the wrong length.
    """
    if samples.grid_shape is None:
        raise InputError("the dose map's samples are not a plane grid; cannot draw them as an image")
    d = np.asarray(dose_j_per_m2, dtype=np.float64).reshape(-1)
    if d.shape[0] != samples.count:
        raise InputError(f"dose has {d.shape[0]} values for {samples.count} samples")
    return np.ascontiguousarray(dose_to_rgba(d, samples.region_mask, style, rows_cols=samples.grid_shape)[::-1])


def png_bytes(rgba: npt.NDArray[np.uint8]) -> bytes:
    """Encode an RGBA image as PNG (for the report and for measuring the frame size)."""
    buf = io.BytesIO()
    Image.fromarray(rgba, mode="RGBA").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()
