"""Benchmark: how fast the demo table is planned (auto corners, Ebola Sudan 99.9 %), in the app and from the CLI.

* ``app_plan``: ``plan_job`` in a warmed-up process (``warm_up(scene)`` ran, as the web app does at start),
  ``repeats`` times, each with the corners dragged 1 mm further along x (a supervisor's corner drag: no run
  repeats another's request): wall and CPU time (``time.process_time``, all threads of this process) of each,
  and the wall time of its parts (surface samples — on another thread beside the robot side —, robot side with
  the coverage plan and its dose checks, predicted maps). Shadow passes off (``JobRequest(shadow_passes=False)``);
  once with the scene's occluder (the mesh of the depth frames), once with the voxel occluder; then one plan with
  the shadow passes.
* ``cli``: ``uvbot plan --scene demo --corners auto ... --json`` in fresh processes, no execution, with and without
  ``--no-shadow-passes``: its ``planning_time_s`` and the whole run's wall and CPU time (user + system, from
  ``resource``). The first run of a new checkout (or after an edit of the scene's code) fills the scene cache
  (``app/job/scene_cache.py``): ``cold`` is that run with an empty cache, ``warm`` the next.

The machine's load average is printed with the figures: wall times on a busy machine say little, CPU times
more (they still grow when other processes share the cores' caches).
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.job import JobRequest, plan_job, warm_up  # noqa: E402
from app.job.scene import load_scene  # noqa: E402
from app.world.surface_helpers import auto_corners  # noqa: E402

REPEATS = 6


def _timed_parts() -> dict[str, float]:
    """Wrap the plan's parts to add up their wall time [s] (a dict filled while plan_job runs).

    Wall, not CPU: the surface samples run on another thread beside the robot side, and the real surface's
    dose map beside the grid's, so the process's CPU time within one part counts the others' too.
    """
    import app.job.plan as plan_module

    wall: dict[str, float] = {}

    def wrap(name: str, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                wall[name] = wall.get(name, 0.0) + time.perf_counter() - t0

        return timed

    for name in ("surface_samples_3d", "dose_maps"):
        setattr(plan_module, name, wrap(name, getattr(plan_module, name)))
    from app.job import robot_plan

    robot_plan.plan_robot = wrap("plan_robot (coverage, dose checks, sweep, IK, timing)", robot_plan.plan_robot)
    return wall


def app_plan(scene: object, request: JobRequest, repeats: int = REPEATS) -> dict[str, object]:
    wall_parts = _timed_parts()
    runs = []
    for k in range(repeats):
        wall_parts.clear()
        dragged = dataclasses.replace(
            request, corners_world_m=request.corners_world_m + np.array([0.001 * (k + 1), 0.0, 0.0])
        )
        w0, c0 = time.perf_counter(), time.process_time()
        plan = plan_job(scene, dragged)  # type: ignore[arg-type]
        runs.append(
            {
                "wall_s": round(time.perf_counter() - w0, 3),
                "cpu_s": round(time.process_time() - c0, 3),
                "parts_wall_s": {k: round(v, 3) for k, v in wall_parts.items()},
                "predicted_min_j_per_m2": round(plan.predicted.grid_verdict.min_dose_j_per_m2, 2),
                "load_1min": round(os.getloadavg()[0], 2),
            }
        )
    return {"runs": runs, "best_wall_s": min(r["wall_s"] for r in runs), "best_cpu_s": min(r["cpu_s"] for r in runs)}


def cli_run(cache_dir: Path, *extra: str) -> dict[str, object]:
    out = Path(tempfile.mkdtemp(prefix="uvbot-bench-"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "app", "plan", "--scene", "demo", "--corners", "auto", "--pathogen", "ebola",
         "--reduction", "99.9", "--out", str(out), "--json", *extra],
        capture_output=True, text=True, cwd=ROOT, check=False, env={**os.environ, "UVBOT_CACHE_DIR": str(cache_dir)},
    )  # fmt: skip
    wall = time.perf_counter() - w0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    report = json.loads(r.stdout) if r.stdout.strip().startswith("{") else {}
    return {
        "args": list(extra),
        "exit_code": r.returncode,
        "planning_time_s": round(float(report.get("planning_time_s", float("nan"))), 3),
        "whole_run_wall_s": round(wall, 2),
        "whole_run_cpu_s": round((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), 2),
        "load_1min": round(os.getloadavg()[0], 2),
    }


def _guarded(fn, *args, **kwargs) -> dict[str, object]:
    """A section's figures, or the error that stopped it (the other sections still report)."""
    try:
        return fn(*args, **kwargs)
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def main() -> None:
    load0 = os.getloadavg()
    cache = Path(tempfile.mkdtemp(prefix="uvbot-bench-cache-"))
    out: dict[str, object] = {
        "name": "plan_speed_demo_table",
        "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "default"),
        "targets": {"app_plan_wall_s": 1.0, "cli_planning_time_s": 0.8, "cli_whole_run_wall_s": 3.0},
    }

    def section(name: str, figures: dict[str, object]) -> None:
        out[name] = figures
        print(json.dumps({name: figures}), file=sys.stderr, flush=True)  # each section as it ends

    section("cli_cold", _guarded(cli_run, cache, "--no-shadow-passes"))
    section("cli_warm", _guarded(cli_run, cache, "--no-shadow-passes"))
    scene = load_scene("demo")
    warm_up(scene)
    request = JobRequest(
        corners_world_m=auto_corners(scene.cloud), reduction_percent=99.9, pathogen="ebola", shadow_passes=False
    )
    section("app_plan", _guarded(app_plan, scene, request))
    # Without the scan's depth frames the scene's shadows come from the voxel occluder (as before the mesh one).
    voxel_scene = dataclasses.replace(scene, depth_images_m=None)
    warm_up(voxel_scene)
    section("app_plan_voxel_occluder", _guarded(app_plan, voxel_scene, request))
    section("app_plan_with_shadow_passes",
            _guarded(app_plan, scene, dataclasses.replace(request, shadow_passes=True), repeats=1))  # fmt: skip
    section("cli_warm_with_shadow_passes", _guarded(cli_run, cache))
    out["load_average_1min_before_after"] = [round(load0[0], 2), round(os.getloadavg()[0], 2)]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
