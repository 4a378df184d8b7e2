"""Benchmark: planning a 1.0 x 0.6 m table at 5 mm cells (no IK), accumulator throughput, time efficiency.

Prints one JSON object. Targets (issue 2 §9): planning < 0.5 s, ≥ 20 000 lamp samples/s, T_min/T_plan ≥ 0.6.
"""

from __future__ import annotations

import json
import time

import numpy as np

from app.dose.accumulator import DoseAccumulator
from app.dose.pathogens import dose_for_reduction
from app.dose.verdict import judge
from app.formats.lamp_files import load_lamp
from app.lamp_path import LampPath
from app.planning.coverage import CoverageParams, plan_coverage
from app.planning.region import make_region
from app.planning.surface_grid import region_grid

TABLE = [[0.5, -0.5, 0.72], [1.1, -0.5, 0.72], [1.1, 0.5, 0.72], [0.5, 0.5, 0.72]]


def _robot_sweep(
    region: object, grid: object, lamp: object, required_dose_j_per_m2: float, t_min: float
) -> dict[str, object]:
    """The table as the robot covers it: drive-along sweep from both sides, timed with the real limits, executed."""
    from app.job.robot_plan import plan_robot
    from app.robot.fetch import kinematics
    from app.robot.sim_backend import SimulatedFetch
    from app.robot.trajectory import lead

    t0 = time.perf_counter()
    _, robot, _, _ = plan_robot(
        region, lamp, required_dose_j_per_m2, CoverageParams(), grid=grid, scene=None, use_robot=True,  # type: ignore[arg-type]
        base_pose_xy_yaw=None, cell_m=0.005,
    )  # fmt: skip
    t_plan = time.perf_counter() - t0
    assert robot is not None
    traj = robot.trajectory
    dt = np.diff(traj.times_s)
    t_on = float(np.sum(dt[traj.lamp_on[:-1]]))
    sim = SimulatedFetch(kinematics())
    res = sim.execute(lead(traj, sim.controller_lag_s))  # type: ignore[arg-type]  # τ ahead, as the job's executor
    acc = DoseAccumulator(lamp, grid)  # type: ignore[arg-type]
    acc.add_path(res.lamp_path)  # the actual motion's lamp poses (FK of the lagging joints and base)
    v = judge(grid, acc.dose_j_per_m2, required_dose_j_per_m2)  # type: ignore[arg-type]
    return {
        "sides": len(robot.parts),
        "planning_s": round(t_plan, 2),
        "t_lamp_on_s": round(t_on, 1),
        "t_total_s": round(float(traj.duration_s), 1),
        "efficiency_lamp_on": round(t_min / t_on, 3),
        "efficiency_total": round(t_min / float(traj.duration_s), 3),
        "executed_min_dose_j_per_m2": round(v.min_dose_j_per_m2, 2),
        "executed_pass": bool(v.passed),
    }


def main() -> None:
    lamp = load_lamp("seed-flashlight")
    required_dose_j_per_m2 = dose_for_reduction(0.0867, 99.9)
    region = make_region(TABLE)
    grid = region_grid(region, cell_m=0.005)
    plan_coverage(region, lamp, required_dose_j_per_m2, CoverageParams(), surface=grid)  # warm-up (numba cache load)
    plan_times = []
    for _ in range(3):
        t0 = time.perf_counter()
        grid = region_grid(region, cell_m=0.005)
        plan = plan_coverage(region, lamp, required_dose_j_per_m2, CoverageParams(), surface=grid)
        plan_times.append(time.perf_counter() - t0)
    # Accumulator throughput: the plan's path resampled at 100 Hz (a joint-state stream).
    t = np.arange(plan.path.times_s[0], plan.path.times_s[-1], 0.01)
    pos = np.column_stack([np.interp(t, plan.path.times_s, plan.path.positions_m[:, k]) for k in range(3)])
    stream = LampPath(times_s=t, positions_m=pos, axes=np.tile(-region.plane.normal, (t.size, 1)))
    acc = DoseAccumulator(lamp, grid)
    t0 = time.perf_counter()
    acc.add_path(stream)
    acc_s = time.perf_counter() - t0
    rate = t.size / acc_s
    t_min = required_dose_j_per_m2 * region.area_m2 / lamp.flux_on_plane_w()
    paper = plan_coverage(region, lamp, required_dose_j_per_m2, CoverageParams(speed_rule="paper"), surface=grid)
    acc_p = DoseAccumulator(lamp, grid)
    acc_p.add_path(paper.path)
    v_paper = judge(grid, acc_p.dose_j_per_m2, required_dose_j_per_m2)
    v_opt = judge(grid, acc.dose_j_per_m2, required_dose_j_per_m2)
    out = {
        "name": "planning",
        "grid_cells": grid.count,
        "plan_time_s": min(plan_times),
        "plan_time_target_s": 0.5,
        "plan_time_pass": min(plan_times) < 0.5,
        "accumulator_samples": int(t.size),
        "accumulator_samples_per_s": rate,
        "accumulator_target_samples_per_s": 20000,
        "accumulator_pass": rate >= 20000,
        "t_min_s": t_min,
        "optimal": {
            "t_plan_s": plan.duration_s,
            "efficiency": t_min / plan.duration_s,
            "speed_m_per_s": plan.speed_m_per_s,
            "lane_spacing_m": plan.lane_spacing_m,
            "lanes": len(plan.lanes),
            "min_dose_j_per_m2": v_opt.min_dose_j_per_m2,
            "coverage_fraction": v_opt.coverage_fraction,
        },
        "paper": {
            "t_plan_s": paper.duration_s,
            "efficiency": t_min / paper.duration_s,
            "speed_m_per_s": paper.speed_m_per_s,
            "min_dose_j_per_m2": v_paper.min_dose_j_per_m2,
            "coverage_fraction": v_paper.coverage_fraction,
        },
        "efficiency_target": 0.6,
        "efficiency_pass": t_min / plan.duration_s >= 0.6,
        "note": "Cartesian plan with the lamp acceleration limit (1 m/s²) and turn speed; 'robot' is the same"
        " table driven by the Fetch (base along the lanes at its navigation limits, arm joint limits for the"
        " lane changes, executed on the lagging simulator); bench_ik.py has the demo scene's table",
        "robot": _robot_sweep(region, grid, lamp, required_dose_j_per_m2, t_min),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
