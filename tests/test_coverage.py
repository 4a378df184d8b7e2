"""Coverage planning: the paper's speeds, the optimal rule's whole-region guarantee, lanes on concave regions."""

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.dose.pathogens import dose_for_reduction
from app.dose.verdict import judge
from app.exceptions import InputError
from app.formats.lamp_files import load_lamp
from app.planning.coverage import CoverageParams, cross_track_profile, paper_speed, plan_coverage
from app.planning.region import make_region
from app.planning.surface_grid import region_grid
from app.planning.timing import time_waypoints

LAMP = load_lamp("seed-flashlight")
TABLE = [[0.5, -0.5, 0.72], [1.1, -0.5, 0.72], [1.1, 0.5, 0.72], [0.5, 0.5, 0.72]]


def test_paper_kernel_d_min() -> None:
    """Algorithm 1 on the seed lamp at 0.30 m: D_min ≈ 15.2 J/m² at V_max = 1 m/s (Σ of 11 measured points x 0.01 s)."""
    ps = paper_speed(LAMP, 0.30, 26.6, CoverageParams())
    # Independent truth: the centre row holds the measured values at 0, ±1 … ±5 cm (mW/cm² x 10).
    measured = [26.96, 21.61, 16.46, 15.11, 6.53, 2.62]
    truth = (measured[0] + 2 * sum(measured[1:])) * 10 * 0.01
    assert ps.d_min_j_per_m2 == pytest.approx(truth, rel=1e-6)
    assert ps.d_min_j_per_m2 == pytest.approx(15.2, abs=0.05)
    assert ps.kernel_w_per_m2.shape == (21, 21)
    assert ps.kernel_w_per_m2[10, 0] == 0.0  # 10 cells out: beyond the 9-cell radius


@pytest.mark.parametrize(("percent", "paper_v"), [(90, 0.571), (99.9, 0.190), (99.999, 0.114)])
def test_paper_speeds(percent: float, paper_v: float) -> None:
    """Ebola Sudan at 90 / 99.9 / 99.999 %: v ≈ 0.571 / 0.190 / 0.114 m/s (the paper's 0.57 / 0.19 / 0.11)."""
    ps = paper_speed(LAMP, 0.30, dose_for_reduction(0.0867, percent), CoverageParams())
    assert ps.speed_m_per_s == pytest.approx(paper_v, abs=0.0015)


def test_paper_lane_spacing_override() -> None:
    """The seed sweep's 2 cm lanes: 30 lanes 2 cm apart over a 0.6 m-wide region at the paper's speed; 0 m refused."""
    region = make_region(TABLE)  # 1.0 m along the lanes, 0.6 m across
    params = CoverageParams(speed_rule="paper", paper_lane_spacing_m=0.02)
    plan = plan_coverage(region, LAMP, dose_for_reduction(0.0867, 99.9), params)
    v = np.array(sorted({round(ln.v_m, 6) for ln in plan.lanes}))
    assert len(v) == 30
    assert np.diff(v) == pytest.approx(0.02, abs=1e-9)
    assert plan.lane_spacing_m == pytest.approx(0.02)
    assert plan.speed_m_per_s == pytest.approx(0.190, abs=0.0015)
    with pytest.raises(InputError, match="paper lane spacing 0"):
        CoverageParams(speed_rule="paper", paper_lane_spacing_m=0.0)


def test_cross_track_profile_integrates_to_flux() -> None:
    """∫g(y)dy = ∫∫E dA = Φ ≈ 1.26 W: the cross-track profile holds all the lamp's flux."""
    y, g = cross_track_profile(LAMP, 0.30)
    assert np.trapezoid(g, y) == pytest.approx(LAMP.flux_on_plane_w(), rel=5e-3)


@pytest.fixture(scope="module")
def table_plans():
    region = make_region(TABLE)
    grid = region_grid(region, cell_m=0.005)
    required_dose_j_per_m2 = dose_for_reduction(0.0867, 99.9)
    out = {}
    for rule in ("optimal", "paper"):
        plan = plan_coverage(region, LAMP, required_dose_j_per_m2, CoverageParams(speed_rule=rule), surface=grid)
        acc = DoseAccumulator(LAMP, grid)
        acc.add_path(plan.path)
        out[rule] = (plan, judge(grid, acc.dose_j_per_m2, required_dose_j_per_m2))
    return region, required_dose_j_per_m2, out


def test_optimal_rule_doses_every_cell(table_plans) -> None:
    """The default rule's planned path gives ≥ D_req x margin everywhere: between lanes, at edges and ends."""
    _, required_dose_j_per_m2, plans = table_plans
    _plan, verdict = plans["optimal"]
    assert verdict.passed
    assert verdict.min_dose_j_per_m2 >= required_dose_j_per_m2 * 1.05 * 0.999
    assert verdict.min_dose_j_per_m2 <= required_dose_j_per_m2 * 1.05 * 1.03  # not wastefully slow either


def test_paper_rule_misses_between_lanes(table_plans) -> None:
    """The paper's rule guarantees only the pass's centre line: much of the table stays below D_req."""
    _, _d_req, plans = table_plans
    plan, verdict = plans["paper"]
    assert plan.speed_m_per_s == pytest.approx(0.190, abs=0.0015)
    assert verdict.coverage_fraction < 0.7
    assert not verdict.passed


def test_optimal_is_time_efficient(table_plans) -> None:
    """T_min/T_plan, with T_min = D_req·A/Φ ≈ 38 s for the table at 99.9 %, is at least 0.5."""
    region, required_dose_j_per_m2, plans = table_plans
    t_min = required_dose_j_per_m2 * region.area_m2 / LAMP.flux_on_plane_w()
    assert t_min == pytest.approx(38.0, abs=0.5)
    assert t_min / plans["optimal"][0].duration_s > 0.5


def test_lanes_on_a_concave_region() -> None:
    """An L-shaped region is covered fully without lanes crossing the notch far outside the region."""
    corners = [[0.5, -0.4, 0.7], [1.0, -0.4, 0.7], [1.0, 0.4, 0.7], [0.8, 0.4, 0.7], [0.8, -0.1, 0.7], [0.5, -0.1, 0.7]]
    region = make_region(corners)
    grid = region_grid(region, cell_m=0.01)
    required_dose_j_per_m2 = 20.0
    plan = plan_coverage(region, LAMP, required_dose_j_per_m2, CoverageParams(), surface=grid)
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(plan.path)
    assert judge(grid, acc.dose_j_per_m2, required_dose_j_per_m2).passed
    # Lanes that run through the notch's rows stop before the notch.
    total_lane_length = sum(lane.u_end_m - lane.u_start_m for lane in plan.lanes)
    bbox_lanes = len({lane.v_m for lane in plan.lanes}) * (
        region.shape.bounds[2] - region.shape.bounds[0] + 2 * plan.overshoot_m
    )
    assert total_lane_length < 0.95 * bbox_lanes


def test_cartesian_timing_respects_speed_and_acceleration() -> None:
    """The timed path never exceeds a segment's speed nor the acceleration limit, and stops at corners."""
    region = make_region(TABLE)
    plan = plan_coverage(region, LAMP, 50.0, CoverageParams())
    path = time_waypoints(plan.waypoints, accel_m_per_s2=0.5, sample_dt_s=0.01)
    dt = 0.01
    t = np.arange(path.times_s[0], path.times_s[-1], dt)
    p = np.column_stack([np.interp(t, path.times_s, path.positions_m[:, k]) for k in range(3)])
    vel = np.diff(p, axis=0) / dt
    assert np.linalg.norm(vel, axis=1).max() <= max(plan.speed_m_per_s, 0.25) * 1.01
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / dt
    assert acc.max() <= 0.5 * 1.05


def test_bad_params() -> None:
    """Impossible planner settings are refused with the allowed range."""
    with pytest.raises(ValueError, match="working height"):
        CoverageParams(height_m=5.0)
    with pytest.raises(ValueError, match="speed rule"):
        CoverageParams(speed_rule="fast")  # type: ignore[arg-type]


def test_cartesian_timing_of_a_tiny_stroke() -> None:
    """A 10 µm stroke between two corners takes 2·√(L/a) (rest to rest), not forever."""
    from app.lamp_path import LampWaypoints

    P = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [0.2 - 1e-5, 0.0, 1.0], [0.0, 0.0, 1.0]])
    wp = LampWaypoints(positions_m=P, axes=np.tile([0.0, 0.0, -1.0], (4, 1)), speed_m_per_s=np.full(3, 0.2),
                       on_surface=np.ones(3, bool))  # fmt: skip
    path = time_waypoints(wp, accel_m_per_s2=0.5)
    one_way = 0.2 / 0.2 + 0.2 / 0.5  # cruise + the accelerating and braking halves' extra time
    assert path.duration_s == pytest.approx(2 * one_way + 2 * np.sqrt(1e-5 / 0.5), abs=0.03)


def test_lane_stops_split_at_the_slow_stretch() -> None:
    """A lane with a slow stretch is three segments (fast, slow, fast) in either direction; without one, one segment."""
    from app.planning.coverage import Lane

    lane = Lane(v_m=0.0, u_start_m=-0.5, u_end_m=0.5, lamp_height_m=0.3, speed_m_per_s=0.2,
                slow_stretches=((-0.1, 0.2, 0.15),))  # fmt: skip
    us, v = lane.stops(-0.5, 0.5)
    assert us == pytest.approx([-0.5, -0.1, 0.2, 0.5])
    assert v == pytest.approx([0.2, 0.15, 0.2])
    us, v = lane.stops(0.5, -0.5)
    assert us == pytest.approx([0.5, 0.2, -0.1, -0.5])
    assert v == pytest.approx([0.2, 0.15, 0.2])
    # The time on the lane: 0.7 m at 0.2 m/s and 0.3 m at 0.15 m/s.
    assert sum(abs(b - a) / s for a, b, s in zip(us[:-1], us[1:], v, strict=True)) == pytest.approx(0.7 / 0.2 + 2.0)
    plain = Lane(v_m=0.0, u_start_m=-0.5, u_end_m=0.5, lamp_height_m=0.3, speed_m_per_s=0.2)
    assert plain.stops(-0.5, 0.5) == ([-0.5, 0.5], [0.2])
