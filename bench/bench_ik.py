"""Benchmark: the demo table's full plan: parts, IK time (< 1 s), efficiency (≥ 0.6), executed dose vs D_req."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.job import JobRequest, execute_job, plan_job
from app.job_robot import lamp_ik
from app.robot.timing import TimingParams, densify, fillet_corners, to_base
from app.scene import load_scene

INSET_M = 0.02


def main() -> None:
    scene = load_scene("demo")
    p = scene.demo.params  # type: ignore[attr-defined]
    x0, x1 = p.table_near_edge_x_m + INSET_M, p.table_near_edge_x_m + p.table_size_m[0] - INSET_M
    y1 = p.table_size_m[1] / 2 - INSET_M
    z = p.table_height_m
    corners = np.array([[x0, -y1, z], [x1, -y1, z], [x1, y1, z], [x0, y1, z]])
    t0 = time.perf_counter()
    plan = plan_job(scene, JobRequest(corners_world_m=corners, reduction_percent=99.9, pathogen="ebola"))
    t_plan = time.perf_counter() - t0
    robot = plan.robot
    ik = lamp_ik()
    step = TimingParams().step_m
    n_dense = n_way = 0
    t_dense = t_way = 0.0
    worst_p = worst_a = 0.0
    for part in robot.parts:  # type: ignore[attr-defined]
        wp = part.coverage.waypoints
        rounded, _ = fillet_corners(wp)
        P_w, A_w, _ = densify(rounded, step)
        P_b, A_b = to_base(part.T_world_base, P_w, A_w)
        t = time.perf_counter()
        res = ik.solve_path(P_b, A_b)
        t_dense += time.perf_counter() - t
        n_dense += P_b.shape[0]
        worst_p = max(worst_p, float(res.position_error_m.max()))
        worst_a = max(worst_a, float(np.degrees(res.axis_error_rad.max())))
        assert res.success.all(), res.summary()
        Pw_b, Aw_b = to_base(part.T_world_base, wp.positions_m, wp.axes)
        t = time.perf_counter()
        ik.solve_path(Pw_b, Aw_b)
        t_way += time.perf_counter() - t
        n_way += Pw_b.shape[0]
    d_req = plan.required_dose_j_per_m2
    t_min = d_req * plan.region.area_m2 / plan.lamp.flux_on_plane_w()
    traj = robot.trajectory  # type: ignore[attr-defined]
    dt = np.diff(traj.times_s)
    t_lamp_on = float(np.sum(dt[traj.lamp_on[:-1]]))
    t_total = float(traj.duration_s)
    t_lanes = 0.0
    for part in robot.parts:  # type: ignore[attr-defined]
        tr = part.timed.trajectory
        t_lanes += float(tr.duration_s)
    t0 = time.perf_counter()
    res = execute_job(plan, time_scale=math.inf, scene=scene).wait()
    t_exec = time.perf_counter() - t0
    v = res.executed.grid_verdict
    sv = res.executed.surface_verdict
    out = {
        "name": "ik_demo_table",
        "parts": len(robot.parts),  # type: ignore[attr-defined]
        "base_poses_xy_yaw": [[round(a, 3) for a in b] for b in robot.base_poses_xy_yaw],  # type: ignore[attr-defined]
        "planning_s": round(t_plan, 1),
        "dense_ik_samples": n_dense,
        "dense_ik_s": round(t_dense, 3),
        "waypoints": n_way,
        "waypoint_ik_s": round(t_way, 3),
        "worst_position_error_mm": round(worst_p * 1e3, 4),
        "worst_axis_error_deg": round(worst_a, 4),
        "target_ik_s": 1.0,
        "pass_ik": t_dense < 1.0,
        "d_req_j_per_m2": round(d_req, 2),
        "t_min_s": round(t_min, 1),
        "t_lamp_on_s": round(t_lamp_on, 1),
        "t_total_s": round(t_total, 1),
        "efficiency_lamp_on": round(t_min / t_lamp_on, 3),
        "efficiency_total": round(t_min / t_total, 3),
        "target_efficiency": 0.6,
        "pass_efficiency": t_min / t_total >= 0.6,
        "speeds_m_per_s": [round(c.speed_m_per_s, 3) for c in plan.coverage],
        "lane_spacing_m": [round(c.lane_spacing_m, 4) for c in plan.coverage],
        "executed_grid_min_dose_j_per_m2": round(v.min_dose_j_per_m2, 2),
        "executed_grid_mean_dose_j_per_m2": round(v.mean_dose_j_per_m2, 2),
        "executed_grid_pass": bool(v.passed),
        "executed_surface_min_dose_j_per_m2": None if sv is None else round(sv.min_dose_j_per_m2, 2),
        "executed_surface_pass": None if sv is None else bool(sv.passed),
        "execution_wall_s": round(t_exec, 1),
        "robot_time_s": round(res.duration_s, 1),
    }
    out["pass"] = bool(out["pass_ik"] and out["pass_efficiency"] and out["executed_grid_pass"])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
