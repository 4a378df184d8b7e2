"""Tests for model-against-measurement at the UV sensors: prediction, ratios and the D_req verdict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.dose.sensor_compare import compare_sensors, predicted_sensor_dose_j_per_m2
from app.exceptions import InputError
from app.sensors.recordings import read_sensor_csv
from app.sensors.serial_reader import SensorArrayReader
from app.sensors.sim_bar import SensorQuirks, SimulatedSensorArray
from tests.test_sensor_sim import _analytic_dose, _diagonal_pass, _seed_lamp


def test_prediction_matches_analytic_pass(shared_dir: Path) -> None:
    """The dose model at the sensors matches the analytic pass dose (scipy quad) within 0.5 % + 0.01 J/m²."""
    path, bar, y = _diagonal_pass()
    predicted = predicted_sensor_dose_j_per_m2(_seed_lamp(shared_dir), path, bar)
    truth = _analytic_dose(shared_dir, y)
    np.testing.assert_array_less(np.abs(predicted - truth), 0.01 + 0.005 * truth)


def test_simulated_array_agrees_with_model(shared_dir: Path) -> None:
    """Simulated real sensors under the pass agree with the model within the default 15 % + 2.5 J/m² everywhere."""
    path, bar, _ = _diagonal_pass()
    lamp = _seed_lamp(shared_dir)
    sim = SimulatedSensorArray(lamp, bar, path, quirks=SensorQuirks(), time_scale=math.inf, duration_s=path.duration_s)
    reader = SensorArrayReader(sim.device_path).start()
    sim.start()
    assert sim.wait(60.0)
    assert reader.wait_for_lines(sim.loops, 15.0)
    reader.stop()
    sim.stop()
    cmp = compare_sensors(reader.snapshot().dose_j_per_m2, predicted_sensor_dose_j_per_m2(lamp, path, bar), 26.5)
    assert not np.any(cmp.disagrees), cmp.verdict
    # Only the three sensors right under the pass (≈ 33–41 J/m²) reach 26.5 J/m².
    assert cmp.below_required.sum() == 12


def test_real_run_verdicts(shared_dir: Path) -> None:
    """The D90 run passes 26.5 J/m²; against 40 J/m² the verdict lists exactly the sensors below 40."""
    path = shared_dir / "data" / "seed_sensor_runs" / "D90.csv"
    last = np.array([float(x) for x in path.read_text().strip().splitlines()[-1].split(",")])
    measured = read_sensor_csv(path).final_j_per_m2
    assert compare_sensors(measured, measured, 26.5).passed
    cmp = compare_sensors(measured, np.full(15, 40.0), 40.0)
    low = np.flatnonzero(last < 40.0)
    assert not cmp.passed
    assert cmp.verdict.startswith(f"{low.size} of 15 sensors below D_req = 40.0 J/m²")
    for i in low:
        assert f"#{i + 1} {last[i]:.1f}" in cmp.verdict


def test_ratio_and_report_dict() -> None:
    """Ratio is measured/predicted (nan where nothing was predicted) and the dict is JSON-serialisable."""
    cmp = compare_sensors([40.0, 20.0, 5.0], [25.0, 20.0, 0.0], 26.5, positions_m=np.zeros((3, 3)))
    np.testing.assert_allclose(cmp.ratio[:2], [1.6, 1.0])
    assert math.isnan(cmp.ratio[2])
    assert cmp.below_required.tolist() == [False, True, True]
    assert cmp.disagrees.tolist() == [True, False, True]  # |Δ| = 15 > 0.15·25 + 2.5 and 5 > 0 + 2.5
    d = json.loads(json.dumps(cmp.to_dict()))
    assert d["sensors"][2]["ratio"] is None
    assert d["passed"] is False
    assert d["ratio_max"] == pytest.approx(1.6)


def test_bad_inputs() -> None:
    """Mismatched lengths, negative doses and D_req ≤ 0 raise InputError naming the problem."""
    with pytest.raises(InputError, match="one value per sensor; got 2 and 3"):
        compare_sensors([1, 2], [1, 2, 3], 10.0)
    with pytest.raises(InputError, match="≥ 0"):
        compare_sensors([-1, 2], [1, 2], 10.0)
    with pytest.raises(InputError, match="required dose 0"):
        compare_sensors([1, 2], [1, 2], 0.0)
