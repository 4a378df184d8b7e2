"""A simulated 15-sensor UV bar measuring an executed run, read through pyserial like the real board.

The bar lies on the marked region (:func:`~app.sensors.sim_bar.sensor_bar_on_region`). The simulated
board follows the executed lamp motion and prints the firmware's line protocol on a pseudo-terminal; the
reader decodes it; the model's dose at the sensors (the same accumulator, fed the same executed lamp poses)
is set beside it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.dose.sensor_compare import compare_sensors, predicted_sensor_dose_j_per_m2
from app.exceptions import SensorStreamError

if TYPE_CHECKING:
    from app.dose.lamp import Lamp
    from app.lamp_path import LampPath
    from app.planning.region import Region


def measure_run_with_sensor_bar(
    lamp: Lamp,
    region: Region,
    executed_path: LampPath,
    required_dose_j_per_m2: float,
    *,
    lamp_decay: bool = False,
    seed: int = 0,
    timeout_s: float = 120.0,
) -> dict[str, Any]:
    """Replay the executed motion over a simulated sensor bar on the region; the report's ``sensors`` section.

    Args:
        lamp: The lamp that ran.
        region: The marked region (the bar lies on it).
        executed_path: The lamp poses the robot actually made.
        required_dose_j_per_m2: D_req, for the comparison [J/m²].
        lamp_decay: Whether the run applied the lamp's output decay.
        seed: Seed of the simulated sensors' calibration.
        timeout_s: Longest wait for the simulated board [s].

    Raises:
        SensorStreamError: the simulated board's stream could not be read in time.
    """
    from app.sensors.serial_reader import SensorArrayReader
    from app.sensors.sim_bar import SimulatedSensorArray, sensor_bar_on_region

    bar = sensor_bar_on_region(region)
    duration = float(executed_path.times_s[-1] - executed_path.times_s[0]) + 0.1
    board = SimulatedSensorArray(
        lamp, bar, executed_path, seed=seed, time_scale=float("inf"), duration_s=duration, apply_decay=lamp_decay,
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
    predicted = predicted_sensor_dose_j_per_m2(lamp, executed_path, bar, apply_decay=lamp_decay)
    out = compare_sensors(snap.dose_j_per_m2, predicted, required_dose_j_per_m2, positions_m=bar).to_dict()
    out["source"] = "simulated 15-sensor bar on the region's centre line, read over a pseudo-terminal"
    out["lines_ok"] = snap.lines_ok
    out["lines_bad"] = snap.lines_bad
    return out
