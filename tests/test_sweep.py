"""Drive-along sweeps: the base drives the lanes, the arm holds the lamp; the dose comes from the lagging motion."""

import math

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.dose.pathogens import dose_for_reduction
from app.formats.lamp_files import load_lamp
from app.job import JobRequest, execute_job, plan_job
from app.job.robot_plan import plan_robot
from app.job.scene import load_scene
from app.planning.coverage import CoverageParams, cross_track_profile
from app.planning.region import make_region
from app.planning.surface_grid import region_grid
from app.robot.fetch import kinematics
from app.robot.sim_backend import SimulatedFetch
from app.robot.trajectory import lead

LAMP = load_lamp("seed-flashlight")
D_REQ = dose_for_reduction(0.0867, 99.9)
# A long, narrow strip at table height: one or two lanes, driven from one side.
STRIP = [[0.6, -0.6, 0.72], [0.7, -0.6, 0.72], [0.7, 0.6, 0.72], [0.6, 0.6, 0.72]]


@pytest.fixture(scope="module")
def strip_run():
    region = make_region(STRIP)
    grid = region_grid(region, cell_m=0.005)
    _, robot, _, notes = plan_robot(
        region, LAMP, D_REQ, CoverageParams(), grid=grid, scene=None, use_robot=True, base_pose_xy_yaw=None,
        cell_m=0.005,
    )  # fmt: skip
    assert robot is not None
    assert "drive-along sweep" in notes[0]
    sim = SimulatedFetch(kinematics())
    # Commanded as the job's executor commands it: τ ahead (JobRequest.lag_compensation, on by default).
    res = sim.execute(lead(robot.trajectory, sim.controller_lag_s))  # type: ignore[arg-type]
    return region, robot, res


def test_strip_lanes_give_the_line_integral(strip_run) -> None:
    """Mid-lane, the executed dose across the strip is Σ g(y − y_j)/v_j, g(y) = ∫E(x, y)dx, within 1 %.

    g is the analytic line integral of the measured profile: the base really carries the lamp at the lane speed.
    """
    region, robot, res = strip_run
    lanes = [ln for p in robot.parts for ln in p.coverage.lanes]
    # A cross-track line of points at the middle of the lanes, on the plane.
    v = np.linspace(-0.12, 0.12, 49) + 0.5 * (region.shape.bounds[1] + region.shape.bounds[3])
    pts = region.plane.to_world(np.column_stack([np.zeros_like(v), v, np.zeros_like(v)]))
    grid = region_grid(region, cell_m=0.005)
    samples = type(grid)(points_m=pts, normals=np.tile(region.plane.normal, (len(pts), 1)), area_m2=np.ones(len(pts)))
    acc = DoseAccumulator(LAMP, samples)
    acc.add_path(res.lamp_path)
    y, g = cross_track_profile(LAMP, CoverageParams().height_m)
    expected = np.asarray(sum(np.interp(v - ln.v_m, y, g, left=0.0, right=0.0) / ln.speed_m_per_s for ln in lanes))
    centre = np.abs(v - np.mean([ln.v_m for ln in lanes])) < 0.05
    np.testing.assert_allclose(acc.dose_j_per_m2[centre], expected[centre], rtol=0.01)


def test_strip_energy_is_flux_times_lamp_on_time(strip_run) -> None:
    """Σ dose·area over a plane wide enough to catch the whole beam = Φ x the executed lamp-on time, within 1 %.

    Energy conservation, lane changes and braking included.
    """
    region, _, res = strip_run
    u0, v0, u1, v1 = region.shape.bounds
    wide = make_region(
        region.plane.to_world(
            [[u0 - 0.5, v0 - 0.35], [u1 + 0.5, v0 - 0.35], [u1 + 0.5, v1 + 0.35], [u0 - 0.5, v1 + 0.35]]
        )
    )
    grid = region_grid(wide, cell_m=0.01)
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(res.lamp_path)
    lp = res.lamp_path
    t_on = float(np.sum(np.diff(lp.times_s)[lp.lamp_on[:-1]]))
    assert float(np.sum(acc.dose_j_per_m2 * grid.area_m2)) == pytest.approx(LAMP.flux_on_plane_w() * t_on, rel=0.01)


def test_strip_sweep_doses_every_cell(strip_run) -> None:
    """The lagging, acceleration-limited motion still gives every cell of the strip ≥ D_req."""
    region, _, res = strip_run
    grid = region_grid(region, cell_m=0.005)
    acc = DoseAccumulator(LAMP, grid)
    acc.add_path(res.lamp_path)
    assert float(acc.dose_j_per_m2[grid.region_mask].min()) >= D_REQ


@pytest.fixture(scope="module")
def demo_sweep():
    scene = load_scene("demo")
    p = scene.demo.params  # type: ignore[attr-defined]
    x0, x1 = p.table_near_edge_x_m + 0.02, p.table_near_edge_x_m + p.table_size_m[0] - 0.02
    y1 = p.table_size_m[1] / 2 - 0.02
    z = p.table_height_m
    corners = np.array([[x0, -y1, z], [x1, -y1, z], [x1, y1, z], [x0, y1, z]])
    # The lanes alone (the shadow passes after them are tests/test_shadow_passes.py's).
    request = JobRequest(corners_world_m=corners, reduction_percent=99.9, pathogen="ebola", shadow_passes=False)
    return scene, plan_job(scene, request)


def test_demo_table_is_swept_from_both_sides_clear_of_the_table(demo_sweep) -> None:
    """The 0.6 m deep demo table is beyond one side's reach: it is swept from two sides.

    The base (radius 0.28 m, the Fetch's footprint) never overlaps the table top, whose extents come from the
    scene's own geometry.
    """
    scene, plan = demo_sweep
    p = scene.demo.params
    robot = plan.robot
    assert len(robot.parts) == 2
    xy = robot.trajectory.Ts_world_base[:, :2, 3]
    tx0, tx1 = p.table_near_edge_x_m, p.table_near_edge_x_m + p.table_size_m[0]
    ty = p.table_size_m[1] / 2
    dx = np.maximum(0.0, np.maximum(tx0 - xy[:, 0], xy[:, 0] - tx1))
    dy = np.maximum(0.0, np.abs(xy[:, 1]) - ty)
    assert float(np.min(np.hypot(dx, dy))) >= 0.28
    # Both sides' bases face along the table (its long side is along y).
    yaw = np.array([b[2] for b in robot.base_poses_xy_yaw])
    np.testing.assert_allclose(np.abs(np.sin(yaw)), 1.0, atol=1e-6)


def test_demo_table_executed_sweep_passes(demo_sweep) -> None:
    """Executed on the lagging simulator, every cell of the table's plane grid gets ≥ D_req."""
    scene, plan = demo_sweep
    res = execute_job(plan, time_scale=math.inf, scene=scene).wait()
    assert res is not None
    v = res.executed.grid_verdict
    assert v.passed, v
    assert v.min_dose_j_per_m2 >= plan.required_dose_j_per_m2


def test_small_patch_lane_ends_are_dosed(demo_sweep) -> None:
    """A 30 x 20 cm patch between the mug and the box, swept across the table: the lane ends get ≥ D_req.

    At the lane ends the arm changes lanes while the base brakes and sets off; they are still dosed in the
    executed (lagging) motion.
    """
    scene, _ = demo_sweep
    corners = np.array([[x, y, 0.72] for x, y in ((0.55, -0.10), (0.85, -0.10), (0.85, 0.10), (0.55, 0.10))])
    request = JobRequest(corners_world_m=corners, reduction_percent=99.9, pathogen="ebola", shadow_passes=False)
    plan = plan_job(scene, request)
    assert plan.robot is not None
    assert plan.robot.mode == "drive_along"
    res = execute_job(plan, time_scale=math.inf, scene=scene).wait()
    assert res is not None
    assert res.executed.grid_verdict.min_dose_j_per_m2 >= plan.required_dose_j_per_m2
