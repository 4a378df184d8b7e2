"""Benchmark: IK + timing of a 3-lane part, and simulated execution speed (target ≥ 20× real time)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.lamp_path import LampWaypoints
from app.robot.ik import LampIk
from app.robot.kinematics import FetchKinematics
from app.robot.lamp_timing import time_lamp_path
from app.robot.sim_backend import SimulatedFetch


def _lanes(xs=(0.5, 0.55, 0.6), half=0.25, run_up=0.2, speed=0.19) -> LampWaypoints:
    P, on = [], []
    for i, x in enumerate(xs):
        sg = 1 if i % 2 == 0 else -1
        P += [
            [x, -(half + run_up) * sg, 1.02],
            [x, -half * sg, 1.02],
            [x, half * sg, 1.02],
            [x, (half + run_up) * sg, 1.02],
        ]
        on += [False, True, False, False]
    W = len(P)
    return LampWaypoints(
        positions_m=np.array(P),
        axes=np.tile([0, 0, -1.0], (W, 1)),
        speed_m_per_s=np.full(W - 1, speed),
        on_surface=np.array(on[:-1]),
    )


def main() -> None:
    kin = FetchKinematics()
    ik = LampIk(kin)
    wp = _lanes()
    t0 = time.perf_counter()
    tp = time_lamp_path(ik, wp, np.eye(4))
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = SimulatedFetch(kin).execute(tp.trajectory)
    t_sim = time.perf_counter() - t0
    factor = float(res.times_s[-1] / t_sim)
    print(
        json.dumps(
            {
                "name": "sim",
                "dense_ik_samples": int(tp.ik.success.size),
                "ik_plus_timing_s": round(t_plan, 3),
                "trajectory_duration_s": round(tp.trajectory.duration_s, 2),
                "sim_wall_s": round(t_sim, 3),
                "faster_than_real_time": round(factor, 1),
                "target_faster_than_real_time": 20,
                "pass": factor >= 20,
            }
        )
    )


if __name__ == "__main__":
    main()
