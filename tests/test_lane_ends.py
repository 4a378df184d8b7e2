"""Lane ends that brake on the surface: the end-dose model against time-stepped integrals and energy."""

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.dose.irradiance import irradiance_square_to_plane_w_per_m2
from app.dose.pathogens import dose_for_reduction
from app.formats.lamp_files import load_lamp
from app.planning.coverage import CoverageParams, cross_track_profile, plan_coverage
from app.planning.lane_ends import EndModel, _time_to_stop_s
from app.planning.region import make_region
from app.planning.surface_grid import region_grid

LAMP = load_lamp("seed-flashlight")
H = 0.30
V, A = 0.22, 0.35
D_REQ = dose_for_reduction(0.0867, 99.9)


def _time_stepped_dose(q_m: float, y_m: float, uncredited_s: float = 0.0, dt_s: float = 1e-4) -> float:
    """∫E dt of a lamp arriving at speed V, braking at A to rest at 0, sampled in time (not in space)."""
    brake_s = V / A
    t_cruise = 1.0  # 0.22 m at V: beyond the footprint of every point tested
    t = np.arange(0.0, t_cruise + brake_s - uncredited_s, dt_s) + dt_s / 2
    x = np.where(
        t < t_cruise,
        -(V**2) / (2 * A) - V * (t_cruise - t),
        -(V**2) / (2 * A) + V * (t - t_cruise) - 0.5 * A * (t - t_cruise) ** 2,
    )
    e = irradiance_square_to_plane_w_per_m2(LAMP, H, x - q_m, np.full_like(x, y_m))
    return float(np.sum(e) * dt_s)


def test_time_to_stop_is_the_kinematics() -> None:
    """From the braking point the lamp needs v/a to stop; from 1 m further, 1/v more (constant speed)."""
    b = V**2 / (2 * A)
    assert float(_time_to_stop_s(np.array([-b]), V, A)[0]) == pytest.approx(V / A, rel=1e-12)
    assert float(_time_to_stop_s(np.array([-b - 1.0]), V, A)[0]) == pytest.approx(V / A + 1.0 / V, rel=1e-12)
    assert float(_time_to_stop_s(np.array([-b / 4]), V, A)[0]) == pytest.approx(V / A / 2, rel=1e-12)


@pytest.mark.parametrize("uncredited_s", [0.0, 0.25])
@pytest.mark.parametrize(("q_m", "y_m"), [(0.0, 0.0), (-0.03, 0.0), (0.02, 0.01), (-0.06, 0.03)])
def test_end_dose_matches_time_stepped_integral(q_m: float, y_m: float, uncredited_s: float) -> None:
    """D(q, y) near the stop equals ∫E dt sampled every 0.1 ms along the braking motion, within 1 %."""
    model = EndModel(LAMP, H, uncredited_s=uncredited_s)
    q, d = model.profile(V, A)
    i = int(np.argmin(np.abs(q - q_m)))
    j = int(np.argmin(np.abs(model.x_m - y_m)))
    truth = _time_stepped_dose(float(q[i]), float(model.x_m[j]), uncredited_s)
    assert float(d[i, j]) == pytest.approx(truth, rel=0.01)


def test_end_dose_far_from_the_stop_is_the_line_integral() -> None:
    """Where the lamp passes at constant speed, D = g(y)/v, g(y) = ∫E dx (the cross-track profile), within 0.5 %."""
    model = EndModel(LAMP, H)
    _, d = model.profile(V, A)
    y, g = cross_track_profile(LAMP, H)
    np.testing.assert_allclose(d[0], np.interp(model.x_m, y, g) / V, rtol=5e-3, atol=1e-3 * float(g.max()) / V)


def test_braking_ends_stop_nearer_and_dose_every_cell() -> None:
    """A 1.0 x 0.6 m table, braking lane ends: the lanes stop nearer the ends than run-ups reach; every cell ≥ D_req."""
    region = make_region([[0.5, -0.5, 0.72], [1.1, -0.5, 0.72], [1.1, 0.5, 0.72], [0.5, 0.5, 0.72]])
    grid = region_grid(region, cell_m=0.005)
    base = CoverageParams(accel_m_per_s2=A, max_speed_m_per_s=0.5)
    run_up = plan_coverage(region, LAMP, D_REQ, base, surface=grid)
    braking = plan_coverage(region, LAMP, D_REQ, CoverageParams(accel_m_per_s2=A, braking_lane_ends=True), surface=grid)
    assert braking.run_up_m == 0.0
    assert braking.overshoot_m < run_up.overshoot_m + run_up.run_up_m
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(braking.path)
    assert float(acc.dose_j_per_m2[grid.region_mask].min()) >= D_REQ
