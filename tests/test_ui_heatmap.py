"""Heat-map colour mapping: scale, opacity, under-dose hatch, orientation, legend, and the viser layer."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.ui.heatmap import (
    UNDER_DOSE_RGB,
    HeatmapStyle,
    colormap_rgb,
    dose_to_rgba,
    grid_image,
    grid_placement,
    legend_html,
    png_bytes,
)

D_REQ = 79.0


def _grid(rows: int = 4, cols: int = 6, cell_m: float = 0.01) -> SurfaceSamples:
    T = np.eye(4)
    T[:3, 3] = (0.5, -0.2, 0.72)
    uu, vv = np.meshgrid(np.arange(cols) * cell_m, np.arange(rows) * cell_m)
    pts = np.column_stack([uu.ravel() + 0.5, vv.ravel() - 0.2, np.full(rows * cols, 0.72)])
    return SurfaceSamples(
        points_m=pts,
        normals=np.tile([0.0, 0.0, 1.0], (rows * cols, 1)),
        area_m2=np.full(rows * cols, cell_m**2),
        inside=np.ones(rows * cols, bool),
        grid_shape=(rows, cols),
        T_world_grid=T,
        cell_m=cell_m,
    )


def test_scale_ends_and_midpoint_are_viridis() -> None:
    """0, D_req and 2·D_req map to viridis' first, middle and last colours (published values)."""
    rgb = colormap_rgb(np.array([0.0, 0.5, 1.0]))
    assert rgb[0].tolist() == [68, 1, 84]
    assert rgb[1].tolist() == [34, 168, 132]
    assert rgb[2].tolist() == [253, 231, 37]


def test_opacity_rises_with_dose_up_to_required() -> None:
    """Alpha grows linearly from min_alpha at 0 to max_alpha at D_req and stays there above it."""
    style = HeatmapStyle(required_dose_j_per_m2=D_REQ, min_alpha=0.2, max_alpha=0.8, hatch_period_px=1000)
    d = np.array([[0.0, D_REQ / 2, D_REQ, 3 * D_REQ]])
    a = dose_to_rgba(d, np.ones_like(d, bool), style, rows_cols=(1, 4))[0, :, 3] / 255
    # Cells below D_req are hatched at cells where (r + c) % period == 0: only (0, 0) here, whose alpha is max.
    assert a[1] == pytest.approx(0.5, abs=1 / 255)
    assert a[2] == pytest.approx(0.8, abs=1 / 255)
    assert a[3] == pytest.approx(0.8, abs=1 / 255)


def test_only_underdosed_region_cells_are_hatched() -> None:
    """Hatch pixels appear on region cells below D_req, never on cells at D_req or outside the region."""
    style = HeatmapStyle(required_dose_j_per_m2=D_REQ, hatch_period_px=2)
    d = np.array([[0.0, 0.0, 100.0, 100.0], [10.0, 10.0, 80.0, 80.0]])
    inside = np.array([[True, False, True, True], [True, True, True, False]])
    rgba = dose_to_rgba(d, inside, style, rows_cols=(2, 4))
    hatched = np.all(rgba[..., :3] == UNDER_DOSE_RGB, axis=-1)
    assert hatched.tolist() == [[True, False, False, False], [False, True, False, False]]


def test_outside_cells_are_fainter() -> None:
    """A cell outside the region is drawn with outside_alpha_factor of the inside opacity."""
    style = HeatmapStyle(required_dose_j_per_m2=D_REQ, outside_alpha_factor=0.5)
    d = np.array([[D_REQ, D_REQ]])
    rgba = dose_to_rgba(d, np.array([[True, False]]), style, rows_cols=(1, 2))
    assert rgba[0, 1, 3] == pytest.approx(rgba[0, 0, 3] * 0.5, abs=1)


def test_grid_image_puts_largest_v_on_top() -> None:
    """Image row 0 is the grid's last row (largest v), so the texture is not mirrored on the plane."""
    g = _grid()
    d = np.zeros(g.count)
    rows, cols = 4, 6
    d[(rows - 1) * cols :] = 2 * D_REQ  # last grid row fully dosed
    img = grid_image(g, d, HeatmapStyle(required_dose_j_per_m2=D_REQ))
    assert img.shape == (4, 6, 4)
    assert img[0, :, :3].tolist() == [[253, 231, 37]] * 6


def test_grid_placement_centres_image_on_grid() -> None:
    """The image's centre is the mean of the cell centres, lifted along the normal; size = cells × cell."""
    g = _grid(rows=4, cols=6, cell_m=0.01)
    T, centre, w, h = grid_placement(g, lift_m=0.002)
    np.testing.assert_allclose(centre, g.points_m.mean(axis=0) + np.array([0.0, 0.0, 0.002]), atol=1e-12)
    assert (w, h) == pytest.approx((0.06, 0.04))
    np.testing.assert_allclose(T[:3, :3], np.eye(3))


def test_png_round_trip_is_lossless() -> None:
    """The PNG written for the report decodes to the same pixels."""
    g = _grid()
    img = grid_image(g, np.linspace(0, 200, g.count), HeatmapStyle(required_dose_j_per_m2=D_REQ))
    back = np.asarray(Image.open(io.BytesIO(png_bytes(img))))
    np.testing.assert_array_equal(back, img)


def test_legend_names_required_dose_and_units() -> None:
    """The legend shows J/m², D_req and the top of the scale."""
    html = legend_html(HeatmapStyle(required_dose_j_per_m2=D_REQ))
    assert "J/m²" in html
    assert "D_req 79" in html
    assert "≥ 158" in html


def test_bad_style_and_non_grid_are_rejected() -> None:
    """A non-positive D_req and a dose of the wrong length raise InputError."""
    with pytest.raises(InputError):
        HeatmapStyle(required_dose_j_per_m2=0.0)
    with pytest.raises(InputError):
        grid_image(_grid(), np.zeros(3), HeatmapStyle(required_dose_j_per_m2=D_REQ))
