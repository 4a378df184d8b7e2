"""Benchmark of shadow passes (issue 13): the demo table's whole job planned with and without them.

Prints one JSON object: plan time, lamp-on time and job duration of the drive-along job on the demo
table (auto corners, Ebola 99.9 %), the predicted verdict on the real surface (below D_req though
reachable, unreachable by light) with the shadow passes and without (``JobRequest.shadow_passes=False``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from app.job.plan import plan_job, warm_up
from app.job.request import JobRequest
from app.job.scene import load_scene
from app.world.surface_helpers import auto_corners


def _lamp_on_s(plan) -> float:
    tr = plan.robot.trajectory
    dt = np.diff(tr.times_s)
    return float(np.sum(dt[tr.lamp_on[:-1]]))


def _run(scene, request) -> dict[str, object]:
    t0 = time.perf_counter()
    plan = plan_job(scene, request)
    v = plan.predicted.surface_verdict
    assert v is not None
    d = v.to_dict()
    return {
        "plan_s": round(time.perf_counter() - t0, 2),
        "lamp_on_s": round(_lamp_on_s(plan), 1),
        "job_s": round(plan.planned_duration_s, 1),
        "predicted_min_j_per_m2": round(v.min_dose_j_per_m2, 1),
        "below_required_reachable_cells": d["below_required_reachable_cells"],
        "unreachable_by_light_cells": d["unreachable_by_light_cells"],
        "unreachable_by_light_area_cm2": round(float(d["unreachable_by_light_area_m2"]) * 1e4, 1),  # type: ignore[arg-type]
        "verdict": d["verdict"],
    }


def main() -> None:
    scene = load_scene("demo")
    t0 = time.perf_counter()
    warm_up(scene)
    warm_s = time.perf_counter() - t0
    request = JobRequest(corners_world_m=auto_corners(scene.cloud), pathogen="ebola", reduction_percent=99.9)
    without = _run(scene, dataclasses.replace(request, shadow_passes=False))
    with_passes = _run(scene, request)
    print(json.dumps({
        "name": "bench_shadows",
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "warm_up_s_incl_mesh_occluder": round(warm_s, 1),
        "without_shadow_passes": without,
        "with_shadow_passes": with_passes,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
