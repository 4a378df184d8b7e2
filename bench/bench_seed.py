"""Benchmark: the seed system's method next to ours on the demo table, planned and executed on the same simulated Fetch.

The seed system: its waypoint generator's lanes 2 cm apart (as the seed code's sweep) at its speed rule, the
paper's Algorithm 1 (0.190 m/s for Ebola Sudan at 99.9 %), i.e. ``speed_rule="paper"`` with
``paper_lane_spacing_m=0.02``. Ours: the default optimal rule. Both go through the same robot planning
(drive-along sweep), the same lagging simulator and the same dose accumulator on the measured motion.

Printed per method: the job's time (first move to last, and lamp on), T_min/T for both (T_min = D_req·A/Φ,
the time a lamp that wastes nothing would need: the flux Φ on the plane delivering D_req to the area A),
the executed minimum and mean dose on the plane grid and on the real surface, coverage (share of cells ≥
D_req) and overdose (mean/D_req).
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

INSET_M = 0.02
SEED_LANE_SPACING_M = 0.02


def _corners(scene: object) -> np.ndarray:
    """The demo table's top, 2 cm in from its edges (as bench_ik)."""
    p = scene.demo.params  # type: ignore[attr-defined]
    x0, x1 = p.table_near_edge_x_m + INSET_M, p.table_near_edge_x_m + p.table_size_m[0] - INSET_M
    y1 = p.table_size_m[1] / 2 - INSET_M
    z = p.table_height_m
    return np.array([[x0, -y1, z], [x1, -y1, z], [x1, y1, z], [x0, y1, z]])


def _row(scene: object, request: JobRequest) -> dict[str, object]:
    t0 = time.process_time()
    plan = plan_job(scene, request)  # type: ignore[arg-type]
    planning_cpu_s = time.process_time() - t0
    d_req = plan.required_dose_j_per_m2
    t_min = d_req * plan.region.area_m2 / plan.lamp.flux_on_plane_w()
    traj = plan.robot.trajectory  # type: ignore[union-attr]
    dt = np.diff(traj.times_s)
    lamp_on_s = float(np.sum(dt[traj.lamp_on[:-1]]))
    res = execute_job(plan, time_scale=math.inf, scene=scene).wait()  # type: ignore[arg-type]
    assert res is not None
    out: dict[str, object] = {
        "speed_rule": request.speed_rule,
        "lanes": sum(len(c.lanes) for c in plan.coverage),
        "lane_spacing_m": round(plan.lane_spacing_m, 4),
        "lane_speeds_m_per_s": sorted({round(ln.speed_m_per_s, 3) for c in plan.coverage for ln in c.lanes}),
        "base_motion": plan.robot.mode,  # type: ignore[union-attr]
        "planning_cpu_s": round(planning_cpu_s, 2),
        "required_dose_j_per_m2": round(d_req, 2),
        "t_min_s": round(t_min, 1),
        "job_time_s": round(float(traj.duration_s), 1),
        "executed_time_s": round(res.duration_s, 1),
        "lamp_on_s": round(lamp_on_s, 1),
        "t_min_over_job": round(t_min / float(traj.duration_s), 3),
        "t_min_over_lamp_on": round(t_min / lamp_on_s, 3),
    }
    for name, v in (("grid", res.executed.grid_verdict), ("surface", res.executed.surface_verdict)):
        if v is None:
            continue
        out[name] = {
            "executed_min_dose_j_per_m2": round(v.min_dose_j_per_m2, 1),
            "executed_mean_dose_j_per_m2": round(v.mean_dose_j_per_m2, 1),
            "coverage_fraction": round(v.coverage_fraction, 4),
            "overdose_mean_over_d_req": round(v.mean_dose_j_per_m2 / d_req, 2),
            "pass": bool(v.passed),
        }
    return out


def main() -> None:
    scene = load_scene("demo")
    corners = _corners(scene)
    common = {
        "corners_world_m": corners, "reduction_percent": 99.9, "pathogen": "ebola",
        "shadow_passes": "--shadow-passes" in sys.argv[1:],  # off by default: the lanes' job, for both methods
    }  # fmt: skip
    seed = _row(scene, JobRequest(**common, speed_rule="paper", paper_lane_spacing_m=SEED_LANE_SPACING_M))  # type: ignore[arg-type]
    ours = _row(scene, JobRequest(**common))  # type: ignore[arg-type]
    print(
        json.dumps(
            {
                "name": "seed_vs_ours_demo_table",
                "pathogen": "Ebola Sudan (seed paper), 99.9 %",
                "seed": seed,
                "ours": ours,
                "job_time_ratio_seed_over_ours": round(seed["job_time_s"] / ours["job_time_s"], 2),  # type: ignore[operator]
            }
        )
    )


if __name__ == "__main__":
    main()
