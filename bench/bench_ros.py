"""ROS through the real rosbridge: joint state → dose-map update latency, and the sustained joint-state rate.

Starts the ROS test rig (../shared/ros: the real roscore + rosbridge_server, built into .ros-build by its
setup.sh) on free ports and the simulated Fetch on ROS (``uvbot sim-robot --ros``, 100 Hz joint states), plans
the tests' strip of the demo table from the base at the origin and runs it through roslibpy (a ~24 s job).
For every dose-map update (the executed accumulator fed a batch of measured states) it takes the wall clock
minus the robot's stamp of the newest joint state in it (one machine, one clock): the latency from the robot's
joint state to the dose map. Also the sustained rate of the measured states over the run and of the raw
/joint_states samples. Prints one JSON object. Targets: median latency < 50 ms, rate ≥ 95 Hz of 100.

Usage: ``python bench/bench_ros.py``.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.job import JobRequest, execute_job, plan_job
from app.ros.backend import RosFetch
from tests.ros_rig import BUILD, RIG_SRC, start_rig, start_sim_robot, stop_rig

STRIP = np.array([[0.5, -0.25, 0.72], [0.7, -0.25, 0.72], [0.7, 0.25, 0.72], [0.5, 0.25, 0.72]])
TARGET_LATENCY_MS = 50.0
TARGET_RATE_HZ = 95.0


def main() -> None:
    if not (RIG_SRC / "start.sh").is_file() or not (BUILD / "env.sh").is_file():
        print(json.dumps({"skipped": f"the ROS rig is absent: run {RIG_SRC}/setup.sh {BUILD} (as root)"}))
        return
    plan = plan_job(None, JobRequest(corners_world_m=STRIP, reduction_percent=99.9, pathogen="ebola",
                                     base_pose_xy_yaw=(0.0, 0.0, 0.0), cell_m=0.01))  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        rig = start_rig(Path(tmp))
        robot = start_sim_robot(rig, Path(tmp), "--no-camera")
        try:
            fetch = RosFetch(rig.url)
            time.sleep(5.0)
            raw_rate_hz = fetch.monitor.joint_rate_hz(window_s=5.0)
            latencies: list[float] = []

            def on_state(state) -> None:
                if fetch.job_start_stamp_s is not None and not state.finished:
                    latencies.append(time.time() - (fetch.job_start_stamp_s + state.robot_time_s))

            result = execute_job(plan, backend=fetch, on_state=on_state).wait()
            fetch.close()
        finally:
            robot.stop()
            stop_rig(rig)
    assert result is not None
    t = result.executed_path.times_s
    lat_ms = 1000.0 * np.array(latencies)
    out = {
        "job_s": round(float(t[-1] - t[0]), 2),
        "dose_map_updates": len(lat_ms),
        "joint_state_to_dose_map_ms": {
            "median": round(float(np.median(lat_ms)), 1),
            "p95": round(float(np.percentile(lat_ms, 95)), 1),
            "max": round(float(lat_ms.max()), 1),
        },
        "measured_state_rate_hz": round((len(t) - 1) / float(t[-1] - t[0]), 1),
        "raw_joint_state_rate_hz": round(raw_rate_hz, 1),
        "longest_gap_ms": round(1000.0 * float(np.diff(t).max()), 1),
        "target": {"median_latency_ms": TARGET_LATENCY_MS, "rate_hz": TARGET_RATE_HZ},
    }
    out["meets_target"] = bool(
        out["joint_state_to_dose_map_ms"]["median"] < TARGET_LATENCY_MS
        and out["measured_state_rate_hz"] >= TARGET_RATE_HZ
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
