"""End to end through app.job: plan → simulated Fetch (lag, limits) → executed dose on the real accumulator."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.job import JobExecution, JobRequest, execute_job, plan_job
from app.job.robot_plan import lamp_path_from_trajectory

STRIP = np.array([[0.5, -0.25, 0.72], [0.7, -0.25, 0.72], [0.7, 0.25, 0.72], [0.5, 0.25, 0.72]])
"""A 0.2 × 0.5 m strip of the demo table, reachable from one base pose."""
BASE = (0.0, 0.0, 0.0)
BASE_SLOW = (0.1, 0.0, 0.0)
"""For the slow (long-run-up) lanes of the decay test: the arm's continuous IK branch holds from here."""
EBOLA_K_M2_PER_J = 0.0867
"""The seed paper's Ebola Sudan rate constant (254 nm)."""


@pytest.fixture(scope="module")
def strip_plan():
    return plan_job(
        None,
        JobRequest(corners_world_m=STRIP, reduction_percent=99.9, pathogen="ebola", base_pose_xy_yaw=BASE, cell_m=0.01),
    )


def test_default_planner_executed_dose_meets_dreq(strip_plan):
    """With run-up, the dose the lagging simulated arm actually delivers is ≥ ln(1000)/k everywhere on the strip."""
    required_dose_j_per_m2 = math.log(1000.0) / EBOLA_K_M2_PER_J  # 79.7 J/m², first-order kinetics
    assert strip_plan.required_dose_j_per_m2 == pytest.approx(required_dose_j_per_m2, rel=1e-3)
    res = execute_job(strip_plan, time_scale=math.inf).wait()
    assert res is not None
    assert not res.stopped_early
    v = res.executed.grid_verdict
    assert v.coverage_fraction == 1.0
    assert v.min_dose_j_per_m2 >= required_dose_j_per_m2
    assert v.passed
    # The executed path is the FK of the actual joints: it lags, but stays within 1 cm of the working height.
    assert res.executed_path.lamp_on is not None
    on = res.executed_path.lamp_on.astype(bool)
    assert np.abs(res.executed_path.positions_m[on, 2] - (0.72 + 0.30)).max() < 0.01


def test_estop_mid_lane_keeps_partial_dose(strip_plan):
    """E-stop halfway along the first lane: dose where the lamp passed, none beyond its footprint, verdict fails."""
    traj = strip_plan.robot.trajectory
    planned = lamp_path_from_trajectory(traj)
    on = np.flatnonzero(traj.lamp_on)
    y0 = planned.positions_m[on[0], 1]
    direction = -np.sign(y0)  # the first lane starts at one end of the strip and runs to the other
    k_mid = on[0] + int(np.argmax(direction * planned.positions_m[on, 1] >= 0.0))
    t_stop = float(traj.times_s[k_mid])
    ex: JobExecution

    def on_state(state):
        if state.robot_time_s >= t_stop:
            ex.stop()

    ex = JobExecution(strip_plan, time_scale=math.inf, on_state=on_state)
    res = ex.start().wait()
    assert res is not None
    assert res.stopped_early
    assert res.duration_s == pytest.approx(t_stop, abs=0.3)  # stopped within the 10-sample batch
    g = res.executed.grid.points_m
    d = res.executed.grid_dose_j_per_m2
    lamp_y = res.executed_path.positions_m[-1, 1]
    passed = direction * (g[:, 1] - lamp_y) < -0.05  # behind the lamp, on the side it came from
    ahead = direction * (g[:, 1] - lamp_y) > 0.16 + 0.02  # beyond the 0.16 m footprint radius ahead
    near_lane = np.abs(g[:, 0] - planned.positions_m[on[0], 0]) < 0.05
    assert np.all(d[passed & near_lane] > 0)
    assert np.all(d[ahead] == 0.0)
    assert not res.executed.grid_verdict.passed
    assert 0 < res.executed.grid_verdict.coverage_fraction < 0.6


def test_fault_mid_run_keeps_the_dose_delivered(strip_plan):
    """A fault halfway (the robot side raises) ends the run with the dose delivered so far as its result.

    The waiter still gets the error; the result is stopped early, says why and fails. Its dose is what the
    lamp delivered until the fault: energy on the grid > 0 and ≤ Φ × the lamp-on time so far (energy
    conservation; part of the 0.32 m footprint falls off the 0.2 m strip).
    """
    traj = strip_plan.robot.trajectory
    t_fault = float(traj.times_s[np.flatnonzero(traj.lamp_on)[0]] + 2.0)  # 2 s after the lamp went on

    def on_state(state):
        if state.robot_time_s >= t_fault:
            raise RuntimeError("arm driver: joint 3 over current")

    ex = JobExecution(strip_plan, time_scale=math.inf, on_state=on_state).start()
    with pytest.raises(RuntimeError, match="over current"):
        ex.wait()
    res = ex.result
    assert res is not None
    assert res.stopped_early
    assert any("over current" in n for n in res.notes)
    assert not res.executed.grid_verdict.passed
    path = res.executed_path
    assert path.lamp_on is not None
    on = path.lamp_on[:-1].astype(bool)
    t_on = float(np.sum(np.diff(path.times_s)[on]))
    assert 1.5 < t_on < 3.0  # stopped within a 10-sample batch of the fault
    grid = res.executed.grid
    energy_j = float(np.sum(res.executed.grid_dose_j_per_m2 * grid.area_m2))
    assert 0 < energy_j <= strip_plan.lamp.flux_on_plane_w() * t_on * 1.02


def test_adaptive_speed_compensates_measured_decay():
    """A 2.5 min job with the measured decay (−9 % by its end) under-doses; with adaptive speed it passes."""
    k = math.log(1000.0) / 800.0  # D_req = 800 J/m²: slow lanes, minutes of robot time
    req = JobRequest(
        corners_world_m=STRIP,
        reduction_percent=99.9,
        k_m2_per_j=k,
        base_pose_xy_yaw=BASE_SLOW,
        cell_m=0.02,
        lamp_decay=True,
    )
    plan = plan_job(None, req)
    assert plan.robot is not None
    assert plan.robot.trajectory.duration_s > 120.0
    plain = execute_job(plan, time_scale=math.inf).wait()
    adaptive_plan = dataclasses.replace(plan, request=dataclasses.replace(req, adaptive_speed=True))
    adaptive = execute_job(adaptive_plan, time_scale=math.inf).wait()
    assert plain is not None
    assert adaptive is not None
    # The measured curve: 87 % of the initial output after 5 min (seed_lamp_discharge.csv, charger).
    assert plan.lamp.power_factor(300.0) == pytest.approx(0.87, abs=0.02)
    assert plain.executed.grid_verdict.min_dose_j_per_m2 < 800.0
    assert not plain.executed.grid_verdict.passed
    assert adaptive.executed.grid_verdict.min_dose_j_per_m2 >= 800.0
    assert adaptive.executed.grid_verdict.passed
    assert adaptive.duration_s > plain.duration_s * 1.05  # it slowed down to keep the dose


PAPER_LANE = np.array([[0.445, -0.4, 0.72], [0.555, -0.4, 0.72], [0.555, 0.4, 0.72], [0.445, 0.4, 0.72]])
"""One paper-rule lane (0.11 m wide, 0.8 m long) straight ahead of the base."""


def _end_to_middle(points_m: np.ndarray, dose: np.ndarray, half_m: float) -> tuple[float, float]:
    line = np.abs(points_m[:, 0] - 0.5) < 0.006
    y, d = points_m[line, 1], dose[line]
    mid = d[np.abs(y) < 0.1].mean()
    return float(d[y < -half_m + 0.01].mean() / mid), float(d[y > half_m - 0.01].mean() / mid)


@pytest.fixture(scope="module")
def paper_run():
    plan = plan_job(
        None,
        JobRequest(
            corners_world_m=PAPER_LANE,
            reduction_percent=99.9,
            pathogen="ebola",
            speed_rule="paper",
            base_pose_xy_yaw=(0.0, 0.0, 0.0),
            cell_m=0.005,
            lag_compensation=False,  # the paper's robot: its controller's lag shows at the lane ends
        ),
    )
    # The paper's lamp was switched by hand: it burned on while the lagging arm caught up with the lane's end.
    from app.robot.fetch import kinematics
    from app.robot.sim_backend import SimParams, SimulatedFetch

    seed_robot = SimulatedFetch(kinematics(), params=SimParams(lamp_on_until_settled=True))
    res = execute_job(plan, time_scale=math.inf, backend=seed_robot).wait()
    return plan, res


def test_paper_rule_overdoses_lane_ends(paper_run):
    """Paper's rule, no run-up or overshoot: both lane ends get ≥ 1.2× the lane middle's executed dose."""
    plan, res = paper_run
    assert plan.coverage[0].run_up_m == 0.0
    assert plan.coverage[0].overshoot_m == 0.0
    start, end = _end_to_middle(res.executed.grid.points_m, res.executed.grid_dose_j_per_m2, 0.4)
    assert start > 1.2
    assert end > 1.2


def test_paper_lane_end_overdose_like_the_measured_run(paper_run, shared_dir):
    """The paper's D90 array saw ends/middle = 1.59; our executed ends exceed the middle the same way (within 2.5×)."""
    rows = [r for r in (shared_dir / "data" / "seed_sensor_runs" / "D90.csv").read_text().splitlines() if r.strip()]
    final = np.array([float(v) for v in rows[-1].split(",")])
    measured = 0.5 * (final[0] + final[-1]) / final[5:10].mean()
    assert measured == pytest.approx(1.6, abs=0.1)
    _plan, res = paper_run
    start, end = _end_to_middle(res.executed.grid.points_m, res.executed.grid_dose_j_per_m2, 0.4)
    ours = 0.5 * (start + end)
    assert 1.2 < ours < 2.5 * measured
