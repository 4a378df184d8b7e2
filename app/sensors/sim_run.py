"""A simulated 15-sensor UV bar measuring an executed run, read through pyserial like the real board.

The bar lies on the marked surface along the lanes' direction, through the region's centre. The
simulated board follows the executed lamp motion and prints the firmware's line protocol on a
pseudo-terminal; the reader decodes it; the model's dose at the sensors (the same accumulator, fed the
same executed lamp poses) is set beside it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.dose.sensor_compare import compare_sensors, predicted_sensor_dose_j_per_m2
from app.exceptions import SensorStreamError


def sensor_bar_on_region(plan: Any, *, length_m: float = 1.0, count: int = 15) -> np.ndarray:
    """Sensor positions (count, 3) [m]: a bar through the region's centre along the plane's u axis, on the surface."""
    from app.sensors.sim_bar import default_sensor_bar

    region = plan.region
    u0, v0, u1, v1 = region.shape.bounds
    length = min(length_m, u1 - u0)
    centre = region.plane.to_world(np.array([[(u0 + u1) / 2, (v0 + v1) / 2]]))[0]
    return default_sensor_bar(centre, region.plane.T_world_plane[:3, 0], length_m=length, count=count)


def measure_run_with_sensor_bar(plan: Any, result: Any, *, seed: int = 0, timeout_s: float = 120.0) -> dict[str, Any]:
    """Replay the executed motion over a simulated sensor bar; the report's ``sensors`` section.

    Raises:
        SensorStreamError: the simulated board's stream could not be read in time.
    """
    from app.sensors.serial_reader import SensorArrayReader
    from app.sensors.sim_bar import SimulatedSensorArray

    bar = sensor_bar_on_region(plan)
    path = result.executed_path
    duration = float(path.times_s[-1] - path.times_s[0]) + 0.1
    board = SimulatedSensorArray(
        plan.lamp, bar, path, seed=seed, time_scale=float("inf"), duration_s=duration,
        apply_decay=plan.request.lamp_decay,
    )  # fmt: skip
    reader = SensorArrayReader(board.device_path, count=len(bar))
    reader.start()
    try:
        board.start()
        if not board.wait(timeout_s):
            raise SensorStreamError(
                f"the simulated sensor board did not finish {duration:.0f} s of data in {timeout_s} s"
            )
        n_lines = int(np.ceil(duration / board.loop_period_s))
        reader.wait_for_lines(n_lines, timeout_s=10.0)
        snap = reader.snapshot()
    finally:
        reader.stop()
        board.stop()
    snap.raise_if_unusable()
    predicted = predicted_sensor_dose_j_per_m2(plan.lamp, path, bar, apply_decay=plan.request.lamp_decay)
    out = compare_sensors(snap.dose_j_per_m2, predicted, plan.required_dose_j_per_m2, positions_m=bar).to_dict()
    out["source"] = "simulated 15-sensor bar on the region's centre line, read over a pseudo-terminal"
    out["lines_ok"] = snap.lines_ok
    out["lines_bad"] = snap.lines_bad
    return out
