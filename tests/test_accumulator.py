"""The dose accumulator against analytic truth: line integral, energy conservation, inverse square, tilt."""

import functools
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.interpolate import PchipInterpolator

from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import irradiance_w_per_m2
from app.dose.lamp import Lamp, RadialProfile
from app.dose.surface import SurfaceSamples
from app.dose.verdict import judge
from app.exceptions import InputError
from app.formats.lamp_files import load_lamp
from app.lamp_path import LampPath
from app.planning.region import make_region
from app.planning.surface_grid import region_grid

LAMP = load_lamp("seed-flashlight")


def _straight_pass(v: float, x0: float, x1: float, y: float, z: float, dt: float = 0.01) -> LampPath:
    t = np.arange(0, (x1 - x0) / v + dt / 2, dt)
    x = x0 + v * t
    return LampPath(
        times_s=t,
        positions_m=np.column_stack([x, np.full_like(x, y), np.full_like(x, z)]),
        axes=np.tile([0.0, 0.0, -1.0], (len(t), 1)),
    )


def _table_grid(cell: float = 0.005):
    return region_grid(make_region([[0, 0, 0.72], [1.0, 0, 0.72], [1.0, 0.6, 0.72], [0, 0.6, 0.72]]), cell_m=cell)


@functools.cache
def _line_integral_j_per_m(shared_dir: Path, y: float) -> float:
    """∫E(√(x² + y²))dx of the measured profile (PCHIP, zero beyond its last radius 0.16 m) [J/m per s]."""
    d = np.loadtxt(shared_dir / "data" / "seed_lamp_profile_0.30m.csv", delimiter=",", comments="#", skiprows=3)
    xs = np.sqrt(max(d[-1, 0] ** 2 - y * y, 0.0))
    if xs == 0:
        return 0.0
    x = np.linspace(-xs, xs, 20_001)
    return float(simpson(PchipInterpolator(d[:, 0], d[:, 1] * 10)(np.hypot(x, y)), x=x))


@pytest.mark.parametrize(("v", "dt"), [(0.05, 0.01), (0.2, 0.01), (0.5, 0.01), (0.2, 0.5)])
def test_line_integral(shared_dir, v: float, dt: float) -> None:
    """A lamp moving straight at constant v gives D(y) = (1/v)∫E(√(x²+y²))dx within 0.2 % (issue: 0.5 %).

    Every cross-track row of the footprint, out to its rim (where the profile steps from 3.2 W/m² to
    zero and the dose falls to ~1 J/m²), at 80 columns; samples at 100 Hz (0.5, 2 and 5 mm apart: the
    dense ones merged into 4 mm sub-steps) and 10 cm apart (fast motion, slow sensor: sub-stepped).
    """
    grid = _table_grid()
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(_straight_pass(v, -0.2, 1.2, 0.3, 1.02, dt=dt))
    assert grid.grid_shape is not None
    dose = acc.dose_j_per_m2.reshape(grid.grid_shape)
    pts = grid.points_m.reshape(*grid.grid_shape, 3)
    for row in range(60, 92):
        y = pts[row, 0, 1] - 0.3
        truth = _line_integral_j_per_m(shared_dir, round(y, 6)) / v
        np.testing.assert_allclose(dose[row, 60:140], truth, rtol=2e-3, err_msg=f"row {row}, y = {y:.4f} m")
    assert np.all(dose[92:, 60:140] == 0.0)  # beyond the rim (y > 0.16 m) nothing


def test_energy_conservation() -> None:
    """Σ dose·cell area = lamp flux on the plane x time within 1 % when the footprint stays on the grid."""
    grid = _table_grid()
    path = _straight_pass(0.1, 0.25, 0.75, 0.3, 1.02)
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(path)
    energy = float(np.sum(acc.dose_j_per_m2 * grid.area_m2))
    assert energy == pytest.approx(LAMP.flux_on_plane_w() * path.duration_s, rel=0.01)


def test_stationary_lamp_inverse_square_and_cosine() -> None:
    """A lamp held still for 10 s: dose = E·t, and at twice the height the on-axis dose is a quarter."""
    pts = np.array([[0.0, 0.0, 0.0]])
    normals = np.array([[0.0, 0.0, 1.0]])
    surf = SurfaceSamples(points_m=pts, normals=normals, area_m2=np.ones(1))
    for h, expected in ((0.3, 269.6 * 10), (0.6, 269.6 / 4 * 10)):
        acc = DoseAccumulator(LAMP, surf)
        acc.add_samples([0.0, 10.0], [[0, 0, h]] * 2, [[0, 0, -1.0]] * 2)
        assert acc.dose_j_per_m2[0] == pytest.approx(expected, rel=1e-6)


def test_tilted_surface_gets_cosine_of_incidence() -> None:
    """A surface tilted by θ about the ray (on axis) receives E·cos θ; a back-facing one nothing."""
    theta = np.deg2rad(40)
    p = np.array([[0.0, 0.0, 0.3]])
    a = np.array([[0.0, 0.0, -1.0]])
    x = np.zeros((3, 3))
    n = np.array([[0, 0, 1.0], [np.sin(theta), 0, np.cos(theta)], [0, 0, -1.0]])
    e = irradiance_w_per_m2(LAMP, p, a, x, n)[0]
    assert e[1] == pytest.approx(e[0] * np.cos(theta), rel=1e-9)
    assert e[2] == 0.0


def test_lamp_off_and_decay() -> None:
    """No dose while the lamp is off; with the decay curve the dose scales by the measured output."""
    surf = SurfaceSamples(points_m=np.zeros((1, 3)), normals=np.array([[0, 0, 1.0]]), area_m2=np.ones(1))
    acc = DoseAccumulator(LAMP, surf)
    acc.add_samples([0.0, 5.0, 10.0], [[0, 0, 0.3]] * 3, [[0, 0, -1.0]] * 3, lamp_on=[False, True, True])
    assert acc.dose_j_per_m2[0] == pytest.approx(269.6 * 5, rel=1e-6)
    decaying = load_lamp("seed-flashlight", with_decay=True)
    acc = DoseAccumulator(decaying, surf, apply_decay=True)
    acc.add_samples([1790.0, 1800.0], [[0, 0, 0.3]] * 2, [[0, 0, -1.0]] * 2)
    factor = float(decaying.power_factor(1795.0))
    assert 0.6 < factor < 0.7  # the battery curve loses a third of its output in 30 min
    assert acc.dose_j_per_m2[0] == pytest.approx(269.6 * 10 * factor, rel=2e-3)


def test_streaming_equals_batch() -> None:
    """Feeding the same path in pieces gives the same dose as in one go."""
    grid = _table_grid(0.01)
    path = _straight_pass(0.3, 0.0, 1.0, 0.3, 1.02)
    one = DoseAccumulator(LAMP, grid)
    one.add_path(path)
    pieces = DoseAccumulator(LAMP, grid)
    for sl in np.array_split(np.arange(len(path.times_s)), 7):
        pieces.add_samples(path.times_s[sl], path.positions_m[sl], path.axes[sl])
    np.testing.assert_allclose(pieces.dose_j_per_m2, one.dose_j_per_m2, rtol=1e-9, atol=1e-9)


def test_verdict_statistics() -> None:
    """min/mean/max, coverage, failing area and uniformity follow from the numbers."""
    surf = SurfaceSamples(
        points_m=np.zeros((4, 3)),
        normals=np.tile([0, 0, 1.0], (4, 1)),
        area_m2=np.full(4, 0.25),
        inside=np.array([True, True, True, False]),
    )
    v = judge(surf, np.array([10.0, 20.0, 30.0, 0.0]), 15.0)
    assert (v.min_dose_j_per_m2, v.mean_dose_j_per_m2, v.max_dose_j_per_m2) == (10.0, 20.0, 30.0)
    assert v.coverage_fraction == pytest.approx(2 / 3)
    assert v.failing_area_m2 == pytest.approx(0.25)
    assert v.uniformity == pytest.approx(3.0)
    assert not v.passed


def test_line_integral_between_two_profiles(shared_dir) -> None:
    """A lamp given at two heights is blended between them, rims included.

    The measured profile at 0.30 m and its similarity image at 0.40 m, lamp at 0.35 m:
    D(y) = s·L(s·y)/v with s = 0.30/0.35 and L the line integral at 0.30 m.
    """
    p0 = LAMP.profiles[0]
    far = RadialProfile(
        height_m=0.40,
        radius_m=p0.radius_m * 0.40 / 0.30,
        irradiance_w_per_m2=p0.irradiance_w_per_m2 * (0.30 / 0.40) ** 2,
    )
    lamp = Lamp(name="two-heights", profiles=(p0, far), wavelength_nm=LAMP.wavelength_nm)
    grid = _table_grid()
    v, s = 0.3, 0.30 / 0.35
    acc = DoseAccumulator(lamp, grid)
    acc.add_path(_straight_pass(v, -0.2, 1.2, 0.3, 0.72 + 0.35))
    assert grid.grid_shape is not None
    dose = acc.dose_j_per_m2.reshape(grid.grid_shape)
    pts = grid.points_m.reshape(*grid.grid_shape, 3)
    for row in range(60, 97):
        y = pts[row, 0, 1] - 0.3
        truth = s * _line_integral_j_per_m(shared_dir, round(s * y, 6)) / v
        np.testing.assert_allclose(dose[row, 60:140], truth, rtol=2e-3, err_msg=f"row {row}, y = {y:.4f} m")


def test_accelerating_lamp(shared_dir) -> None:
    """A lamp speeding up gives D(x, y) = ∫ E(√((x − X)² + y²)) / v(X) dX, v(X) = √(v0² + 2a(X − X0)).

    From 0.05 to 0.38 m/s at 0.05 m/s², 100 Hz samples (merged while the motion is steady), within 0.2 %
    at rows out to the rim and columns from the slow start to the fast end.
    """
    d = np.loadtxt(shared_dir / "data" / "seed_lamp_profile_0.30m.csv", delimiter=",", comments="#", skiprows=3)
    profile = PchipInterpolator(d[:, 0], d[:, 1] * 10)
    v0, acc_m_per_s2, x0, x1 = 0.05, 0.05, -0.2, 1.2
    t_end = (np.sqrt(v0**2 + 2 * acc_m_per_s2 * (x1 - x0)) - v0) / acc_m_per_s2
    t = np.arange(0.0, t_end, 0.01)
    x = x0 + v0 * t + 0.5 * acc_m_per_s2 * t**2
    path = LampPath(
        times_s=t, positions_m=np.column_stack([x, np.full_like(x, 0.3), np.full_like(x, 1.02)]),
        axes=np.tile([0.0, 0.0, -1.0], (len(t), 1)),
    )  # fmt: skip
    grid = _table_grid()
    assert grid.grid_shape is not None
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(path)
    dose = acc.dose_j_per_m2.reshape(grid.grid_shape)
    pts = grid.points_m.reshape(*grid.grid_shape, 3)
    for row in (60, 70, 80, 88, 91):
        for col in (10, 60, 120, 190):
            px, py = pts[row, col, 0], pts[row, col, 1] - 0.3
            half = np.sqrt(0.16**2 - py * py)
            xs = np.linspace(px - half, px + half, 20_001)
            v = np.sqrt(v0**2 + 2 * acc_m_per_s2 * (xs - x0))
            truth = simpson(profile(np.hypot(xs - px, py)) / v, x=xs)
            assert dose[row, col] == pytest.approx(truth, rel=2e-3), f"row {row}, col {col}"


def test_bad_samples_are_refused_and_nothing_is_lost() -> None:
    """A NaN pose, a zero axis or a time going back is refused by name; the dose so far and the stream stay."""
    grid = _table_grid(cell=0.01)
    acc = DoseAccumulator(LAMP, grid)
    down = [[0.0, 0.0, -1.0]] * 2
    acc.add_samples([0.0, 1.0], [[0.3, 0.3, 1.02], [0.3, 0.3, 1.02]], down)
    before = acc.dose_j_per_m2
    assert before.max() > 0
    for times, positions, axes, match in (
        ([1.5, 2.0], [[0.3, 0.3, 1.02], [np.nan, 0.3, 1.02]], down, r"lamp sample 1 is not a finite pose"),
        ([1.5, 2.0], [[0.3, 0.3, 1.02]] * 2, [[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]], r"lamp sample 1 has a zero axis"),
        ([0.5, 2.0], [[0.3, 0.3, 1.02]] * 2, down, r"got 0.5 s after 1.0 s"),
    ):
        with pytest.raises(InputError, match=match):
            acc.add_samples(times, positions, axes)
        np.testing.assert_array_equal(acc.dose_j_per_m2, before)
    acc.add_samples([2.0], [[0.3, 0.3, 1.02]], [[0.0, 0.0, -1.0]])  # the stream goes on from t = 1 s
    np.testing.assert_allclose(acc.dose_j_per_m2, 2 * before, rtol=1e-12)
