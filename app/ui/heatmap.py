"""Dose map → RGBA pixels: a pure colour mapping of the dose numbers the core computed (no physics here)."""

from __future__ import annotations

import dataclasses
import io
import time

import numpy as np
import numpy.typing as npt
import viser
from PIL import Image

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.robot.kinematics import rotation_to_wxyz

FloatArray = npt.NDArray[np.float64]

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


def grid_placement(samples: SurfaceSamples, *, lift_m: float = 0.015) -> tuple[FloatArray, FloatArray, float, float]:
    """Where a grid image goes: (T_world_image (4, 4), centre [m], width [m], height [m]).

    The image's centre sits at the grid's centre, ``lift_m`` along the normal so the cloud's points (with
    their scan noise) do not poke through it; its x/y axes are the grid's u/v axes.
    """
    if samples.grid_shape is None or samples.T_world_grid is None or samples.cell_m is None:
        raise InputError("the dose map's samples are not a plane grid; cannot place an image")
    rows, cols = samples.grid_shape
    T = samples.T_world_grid.copy()
    centre_local = np.array([(cols - 1) / 2 * samples.cell_m, (rows - 1) / 2 * samples.cell_m, lift_m])
    T[:3, 3] = T[:3, :3] @ centre_local + samples.T_world_grid[:3, 3]
    return T, T[:3, 3].copy(), cols * samples.cell_m, rows * samples.cell_m


def png_bytes(rgba: npt.NDArray[np.uint8]) -> bytes:
    """Encode an RGBA image as PNG (for the report and for measuring the frame size)."""
    buf = io.BytesIO()
    Image.fromarray(rgba, mode="RGBA").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def legend_html(style: HeatmapStyle, *, n_stops: int = 7) -> str:
    """A colour bar in J/m² (0, D_req, 2·D_req) with the under-dose hatch explained, as HTML for the panel."""
    fr = np.linspace(0.0, 1.0, n_stops)
    stops = ", ".join(f"rgb({r},{g},{b}) {100 * f:.0f}%" for f, (r, g, b) in zip(fr, colormap_rgb(fr), strict=True))
    d_req, d_max = style.required_dose_j_per_m2, style.scale_max_j_per_m2
    hatch = "rgb({},{},{})".format(*UNDER_DOSE_RGB)
    return (
        '<div style="font-size:0.8em;padding:2px 0">'
        "<div><b>Dose [J/m²]</b></div>"
        f'<div style="height:12px;border-radius:3px;background:linear-gradient(to right, {stops})"></div>'
        '<div style="display:flex;justify-content:space-between">'
        f"<span>0</span><span>D_req {d_req:.3g}</span><span>≥ {d_max:.3g}</span></div>"
        '<div style="margin-top:3px"><span style="display:inline-block;width:12px;height:12px;vertical-align:middle;'
        f'background:repeating-linear-gradient(45deg, {hatch} 0 2px, transparent 2px 5px);border:1px solid {hatch}">'
        f"</span> below D_req (hatched) · opacity rises with dose</div></div>"
    )


class HeatmapLayer:
    """The dose map on the surface as one image node whose texture is replaced each frame.

    Replacing the texture costs one PNG of rows×cols RGBA pixels per frame (≈ 20–60 KB for the demo table)
    instead of a vertex-coloured GLB of the same grid (≈ 0.5 MB); see docs/ui.md for the measurements.
    """

    def __init__(self, server: viser.ViserServer, *, name: str = "/dose/heatmap") -> None:
        """An empty layer."""
        self.server = server
        self.name = name
        self._handle: viser.ImageHandle | viser.PointCloudHandle | None = None
        self._key: tuple | None = None
        self.frames = 0
        self.last_frame_ms = 0.0

    def clear(self) -> None:
        """Remove the heat map from the scene."""
        if self._handle is not None:
            self._handle.remove()
        self._handle, self._key = None, None

    def show(self, samples: SurfaceSamples, dose_j_per_m2: npt.ArrayLike, style: HeatmapStyle) -> None:
        """Draw (or redraw) the dose map: an image on a plane grid, coloured points otherwise."""
        t0 = time.perf_counter()
        key = (id(samples), samples.count)
        if samples.grid_shape is not None:
            rgba = grid_image(samples, dose_j_per_m2, style)
            if self._key == key and isinstance(self._handle, viser.ImageHandle):
                self._handle.image = rgba
            else:
                self.clear()
                T, centre, width_m, height_m = grid_placement(samples)
                self._handle = self.server.scene.add_image(
                    self.name, rgba, width_m, height_m, format="png", wxyz=rotation_to_wxyz(T[:3, :3]),
                    position=centre, cast_shadow=False, receive_shadow=False,
                )  # fmt: skip
        else:
            d = np.asarray(dose_j_per_m2, dtype=np.float64).reshape(-1)
            colors = colormap_rgb(d / style.scale_max_j_per_m2)
            under = samples.region_mask & (d < style.required_dose_j_per_m2)
            colors[under] = UNDER_DOSE_RGB
            if self._key == key and isinstance(self._handle, viser.PointCloudHandle):
                self._handle.colors = colors
            else:
                self.clear()
                pts = samples.points_m + 0.002 * samples.normals
                self._handle = self.server.scene.add_point_cloud(
                    self.name, pts.astype(np.float32), colors, point_size=0.006
                )
        self._key = key
        self.frames += 1
        self.last_frame_ms = 1000.0 * (time.perf_counter() - t0)
