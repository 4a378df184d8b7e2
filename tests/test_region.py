"""Region: plane fit, polygon validation, grid, and bad corners."""

import numpy as np
import pytest

from app.exceptions import RegionError
from app.planning.region import fit_plane, make_region
from app.planning.surface_grid import region_grid


def test_plane_fit_on_noisy_points() -> None:
    """A tilted plane with 2 mm noise is recovered: normal within 0.5°, RMS ≈ the noise."""
    rng = np.random.default_rng(0)
    n_true = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    u = np.cross(n_true, [1, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n_true, u)
    ab = rng.uniform(-0.5, 0.5, (400, 2))
    pts = np.array([0.5, 0.0, 0.8]) + ab[:, :1] * u + ab[:, 1:] * w + rng.normal(0, 0.002, (400, 1)) * n_true
    plane = fit_plane(pts)
    angle = np.degrees(np.arccos(min(1.0, abs(plane.normal @ n_true))))
    assert angle < 0.5
    assert plane.rms_m == pytest.approx(0.002, rel=0.15)
    assert plane.normal[2] > 0


def test_rectangle_region_area_and_longest_axis() -> None:
    """A 1.0 x 0.6 m rectangle has area 0.6 m² and lanes (plane x) along its 1.0 m side."""
    r = make_region([[0.5, -0.5, 0.72], [1.1, -0.5, 0.72], [1.1, 0.5, 0.72], [0.5, 0.5, 0.72]])
    assert r.area_m2 == pytest.approx(0.6, rel=1e-9)
    assert abs(r.plane.T_world_plane[1, 0]) == pytest.approx(1.0, abs=1e-9)  # u along world y


@pytest.mark.parametrize(
    ("corners", "match"),
    [
        ([[0, 0, 0], [1, 0, 0]], "at least 3 corners"),
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], "collinear"),
        ([[0, 0, 0], [0.001, 0, 0], [1, 1, 0]], "coincide"),
        ([[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]], "crosses itself"),
        ([[0, 0, 0], [1, 0, float("nan")], [1, 1, 0]], "finite"),
    ],
)
def test_bad_corners_are_refused(corners: list, match: str) -> None:
    """Too few, collinear, duplicate, self-crossing or non-finite corners raise RegionError naming the problem."""
    with pytest.raises(RegionError, match=match):
        make_region(corners)


def test_grid_marks_the_polygon() -> None:
    """The grid's inside cells cover the polygon's area to within one cell row."""
    r = make_region([[0, 0, 0], [0.4, 0, 0], [0.4, 0.4, 0], [0.2, 0.1, 0], [0, 0.4, 0]])  # concave
    g = region_grid(r, cell_m=0.005)
    inside_area = g.region_mask.sum() * 0.005**2
    assert inside_area == pytest.approx(r.area_m2, rel=0.03)
