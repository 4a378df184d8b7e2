"""The heat map on the surface: the dose image (app.io.dose_image) placed in the scene, with its legend."""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
import viser

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.geometry import rotation_to_wxyz
from app.io.dose_image import (
    SCALE_MAX_FACTOR,
    UNDER_DOSE_RGB,
    HeatmapStyle,
    colormap_rgb,
    dose_to_rgba,
    grid_image,
    png_bytes,
)

FloatArray = npt.NDArray[np.float64]


__all__ = [
    "SCALE_MAX_FACTOR",
    "UNDER_DOSE_RGB",
    "HeatmapLayer",
    "HeatmapStyle",
    "colormap_rgb",
    "dose_to_rgba",
    "grid_image",
    "grid_placement",
    "legend_html",
    "png_bytes",
]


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


def legend_html(style: HeatmapStyle, *, n_stops: int = 7) -> str:
    """A colour bar in J/m² (0, D_req, 2·D_req) with the under-dose hatch explained, as HTML for the panel."""
    fr = np.linspace(0.0, 1.0, n_stops)
    stops = ", ".join(f"rgb({r},{g},{b}) {100 * f:.0f}%" for f, (r, g, b) in zip(fr, colormap_rgb(fr), strict=True))
    required_dose_j_per_m2, d_max = style.required_dose_j_per_m2, style.scale_max_j_per_m2
    hatch = "rgb({},{},{})".format(*UNDER_DOSE_RGB)
    return (
        '<div style="font-size:0.8em;padding:2px 0">'
        "<div><b>Dose [J/m²]</b></div>"
        f'<div style="height:12px;border-radius:3px;background:linear-gradient(to right, {stops})"></div>'
        '<div style="display:flex;justify-content:space-between">'
        f"<span>0</span><span>D_req {required_dose_j_per_m2:.3g}</span><span>≥ {d_max:.3g}</span></div>"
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
