"""Benchmark: the demo table's full plan: IK time (< 1 s), time efficiency (≥ 0.6), executed dose vs D_req.

Two plans of the same table: part by part (one base pose per arm's reach: the dense IK benchmark) and the
default drive-along sweep (one lane layout, the base drives each lane from both sides of the table).
Efficiency T_min/T: over the lamp-on time (the coverage motion with the robot's real limits: base
acceleration along lanes, arm joint limits for the lane changes) and over the whole job (plus the arm's
moves, settling, and the drive around the table). Issue 15's targets: ≥ 0.75 and ≥ 0.65.

Without the shadow passes (``JobRequest(shadow_passes=False)``: the lanes' job); ``--shadow-passes`` plans them too.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.job import JobRequest, execute_job, plan_job
from app.job.scene import load_scene
from app.robot.fetch import lamp_ik
from app.robot.lamp_timing import densify, fillet_corners, to_base
from app.robot.trajectory import TimingParams

INSET_M = 0.02
SHADOW_PASSES = "--shadow-passes" in sys.argv[1:]


def lamp_off_moves(p: object) -> dict[str, float]:
    """The lamp-off time before the first lamp-on sample and the lamp-off time between sides [s]."""
    traj = p.robot.trajectory  # type: ignore[attr-defined]
    on = np.flatnonzero(traj.lamp_on)
    dt = np.diff(traj.times_s)
    off = ~traj.lamp_on[:-1]
    first, last = int(on[0]), int(on[-1])
    return {
        "t_before_first_lamp_on_s": round(float(traj.times_s[first]), 2),
        "t_lamp_off_between_s": round(float(np.sum(dt[first:last][off[first:last]])), 2),
    }


def main() -> None:
    scene = load_scene("demo")
    p = scene.demo.params  # type: ignore[attr-defined]
    x0, x1 = p.table_near_edge_x_m + INSET_M, p.table_near_edge_x_m + p.table_size_m[0] - INSET_M
    y1 = p.table_size_m[1] / 2 - INSET_M
    z = p.table_height_m
    corners = np.array([[x0, -y1, z], [x1, -y1, z], [x1, y1, z], [x0, y1, z]])
    t0 = time.perf_counter()
    common = {
        "corners_world_m": corners, "reduction_percent": 99.9, "pathogen": "ebola", "shadow_passes": SHADOW_PASSES,
    }  # fmt: skip
    sweep = plan_job(scene, JobRequest(**common))  # type: ignore[arg-type]
    t_plan_sweep = time.perf_counter() - t0
    t0 = time.perf_counter()
    plan = plan_job(scene, JobRequest(**common, drive_along=False))  # type: ignore[arg-type]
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
    required_dose_j_per_m2 = plan.required_dose_j_per_m2
    t_min = required_dose_j_per_m2 * plan.region.area_m2 / plan.lamp.flux_on_plane_w()

    def times(p: object) -> tuple[float, float]:
        traj = p.robot.trajectory  # type: ignore[attr-defined]
        dt = np.diff(traj.times_s)
        return float(np.sum(dt[traj.lamp_on[:-1]])), float(traj.duration_s)

    def executed(p: object) -> dict[str, object]:
        t0 = time.perf_counter()
        res = execute_job(p, time_scale=math.inf, scene=scene).wait()  # type: ignore[arg-type]
        v, sv = res.executed.grid_verdict, res.executed.surface_verdict
        return {
            "executed_grid_min_dose_j_per_m2": round(v.min_dose_j_per_m2, 2),
            "executed_grid_mean_dose_j_per_m2": round(v.mean_dose_j_per_m2, 2),
            "executed_grid_pass": bool(v.passed),
            "executed_surface_min_dose_j_per_m2": None if sv is None else round(sv.min_dose_j_per_m2, 2),
            "executed_surface_pass": None if sv is None else bool(sv.passed),
            "execution_wall_s": round(time.perf_counter() - t0, 1),
            "robot_time_s": round(res.duration_s, 1),
        }

    on_parts, total_parts = times(plan)
    on_sweep, total_sweep = times(sweep)
    out = {
        "name": "ik_demo_table",
        "d_req_j_per_m2": round(required_dose_j_per_m2, 2),
        "t_min_s": round(t_min, 1),
        "parts_plan": {
            "parts": len(robot.parts),  # type: ignore[attr-defined]
            "base_poses_xy_yaw": [[round(a, 3) for a in b] for b in robot.base_poses_xy_yaw],  # type: ignore[attr-defined]
            "planning_s": round(t_plan, 1),
            "dense_ik_samples": n_dense,
            "dense_ik_s": round(t_dense, 3),
            "waypoints": n_way,
            "waypoint_ik_s": round(t_way, 3),
            "worst_position_error_mm": round(worst_p * 1e3, 4),
            "worst_axis_error_deg": round(worst_a, 4),
            "t_lamp_on_s": round(on_parts, 1),
            "t_total_s": round(total_parts, 1),
            "efficiency_lamp_on": round(t_min / on_parts, 3),
            "efficiency_total": round(t_min / total_parts, 3),
            **executed(plan),
        },
        "sweep_plan": {
            "sides": len(sweep.robot.parts),  # type: ignore[union-attr]
            "lanes": sum(len(p.coverage.lanes) for p in sweep.robot.parts),  # type: ignore[union-attr]
            "lane_speeds_m_per_s": [round(ln.speed_m_per_s, 3) for p in sweep.robot.parts for ln in p.coverage.lanes],  # type: ignore[union-attr]
            "planning_s": round(t_plan_sweep, 1),
            "t_lamp_on_s": round(on_sweep, 1),
            "t_total_s": round(total_sweep, 1),
            "efficiency_lamp_on": round(t_min / on_sweep, 3),
            "efficiency_total": round(t_min / total_sweep, 3),
            **lamp_off_moves(sweep),
            **executed(sweep),
        },
        "target_ik_s": 1.0,
        "pass_ik": t_dense < 1.0,
        "shadow_passes": SHADOW_PASSES,
        "target_efficiency_lamp_on": 0.75,
        "target_efficiency_total": 0.65,
        "pass_efficiency_lamp_on": t_min / on_sweep >= 0.75,
        "pass_efficiency_total": t_min / total_sweep >= 0.65,
    }
    out["pass"] = bool(
        out["pass_ik"] and out["pass_efficiency_lamp_on"] and out["sweep_plan"]["executed_grid_pass"]  # type: ignore[index]
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
