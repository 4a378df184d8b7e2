"""Jobs without the arm: touch-up adds to an earlier run, reports are written atomically."""

import json
from pathlib import Path

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.exceptions import InputError
from app.io import report as report_io
from app.job import ExecutionResult, JobRequest, maps_from, plan_job, plan_touch_up
from app.lamp_path import LampPath

CORNERS = np.array([[0.50, -0.2, 0.72], [0.70, -0.2, 0.72], [0.70, 0.2, 0.72], [0.50, 0.2, 0.72]])


@pytest.fixture(scope="module")
def plan_and_half_run():
    plan = plan_job(
        None, JobRequest(corners_world_m=CORNERS, reduction_percent=99.9, pathogen="ebola", use_robot=False)
    )
    p = plan.planned_path
    n = len(p.times_s) // 2
    half = LampPath(times_s=p.times_s[:n], positions_m=p.positions_m[:n], axes=p.axes[:n])
    acc = DoseAccumulator(plan.lamp, plan.predicted.grid)
    acc.add_path(half)
    run = ExecutionResult(
        executed=maps_from(acc, None, plan.required_dose_j_per_m2), duration_s=half.duration_s, stopped_early=True,
        executed_path=half,
    )  # fmt: skip
    return plan, run


def test_half_run_fails_and_touch_up_completes_it(plan_and_half_run) -> None:
    """A run stopped halfway leaves cells below D_req; the touch-up pass over them brings every cell to D_req."""
    plan, run = plan_and_half_run
    assert plan.predicted.verdict.passed
    assert not run.executed.verdict.passed
    touch = plan_touch_up(None, plan, run)
    assert touch.prior is run.executed
    assert touch.predicted.verdict.passed
    assert touch.predicted.verdict.min_dose_j_per_m2 >= plan.required_dose_j_per_m2
    # The prior dose is carried: no cell has less than it had.
    assert np.all(touch.predicted.grid_dose_j_per_m2 >= run.executed.grid_dose_j_per_m2 - 1e-9)
    # Only the under-dosed part is flown again: the touch-up is shorter than the whole plan.
    assert touch.planned_duration_s < plan.planned_duration_s
    # What the planner did is a note, not a warning (the supervisor's warnings are for things to heed).
    assert any(n.startswith("touch-up:") for n in touch.notes)
    assert not any("touch-up" in w for w in touch.warnings)


def test_touch_up_with_nothing_to_do(plan_and_half_run) -> None:
    """When every cell reached D_req there is nothing to touch up, and the user is told so."""
    plan, _ = plan_and_half_run
    full = ExecutionResult(
        executed=plan.predicted, duration_s=1.0, stopped_early=False, executed_path=plan.planned_path
    )
    with pytest.raises(InputError, match="nothing to touch up"):
        plan_touch_up(None, plan, full)


def test_report_folder_is_atomic(plan_and_half_run, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A report folder appears whole or not at all; a failure mid-write leaves earlier reports untouched."""
    plan, run = plan_and_half_run
    rep = report_io.build_report(plan, run, supervisor="rejected")
    first = report_io.write_report_folder(tmp_path, plan, run, rep)
    assert {p.name for p in first.iterdir()} == {
        "report.json", "dose_predicted.npz", "dose_executed.npz", "heatmap.png", "cells.csv", "certificate.pdf",
        "SHA256SUMS",
    }  # fmt: skip
    saved = json.loads((first / "report.json").read_text())
    assert saved["verdict"] == "fail"
    assert saved["supervisor"]["decision"] == "rejected"
    assert saved["executed"]["stopped_early"] is True

    def broken(*_a, **_k) -> bytes:
        raise OSError("disk full")

    monkeypatch.setattr(report_io, "_cells_csv", broken)
    with pytest.raises(OSError, match="disk full"):
        report_io.write_report_folder(tmp_path, plan, run, rep)
    assert [p.name for p in tmp_path.iterdir()] == [first.name]
    assert json.loads((first / "report.json").read_text()) == saved


def test_sensor_bar_measures_the_run(plan_and_half_run) -> None:
    """A simulated 15-sensor bar read over a pty agrees with the model within the sensor's tolerance."""
    plan, _ = plan_and_half_run
    from app.sensors.sim_run import measure_run_with_sensor_bar

    run = ExecutionResult(executed=plan.predicted, duration_s=plan.planned_duration_s, stopped_early=False,
                          executed_path=plan.planned_path)  # fmt: skip
    out = measure_run_with_sensor_bar(
        plan.lamp,
        plan.region,
        run.executed_path,
        plan.required_dose_j_per_m2,
        lamp_decay=plan.request.lamp_decay,
        seed=1,
    )
    assert len(out["sensors"]) == 15
    assert out["lines_bad"] == 0
    measured = np.array([s["measured_j_per_m2"] for s in out["sensors"]])
    predicted = np.array([s["predicted_j_per_m2"] for s in out["sensors"]])
    # ±1 mW/cm² (10 W/m²) over the ~1 s each sensor spends under the bright core at ~0.2 m/s, plus the gate.
    assert np.all(np.abs(measured - predicted) <= 0.25 * predicted + 10.0)
    assert np.all(predicted >= plan.required_dose_j_per_m2 * 0.99)


def test_execution_keeps_the_actual_lamp_samples(plan_and_half_run) -> None:
    """Streamed lamp samples are kept in order and integrated; the lamp state in between is interpolated."""
    from app.job import ExecState, JobExecution

    plan, _ = plan_and_half_run
    ex = JobExecution(plan)
    p = plan.planned_path
    for chunk in np.array_split(np.arange(len(p.times_s)), 9):  # as the robot side streams them
        on = np.ones(chunk.size, bool)
        ex._on_samples(
            p.times_s[chunk], p.positions_m[chunk], p.axes[chunk], on, ExecState(0, 0, None, None, None, False)
        )
    got = ex.executed_path_so_far()
    assert got is not None
    np.testing.assert_array_equal(got.times_s, p.times_s)
    np.testing.assert_array_equal(got.positions_m, p.positions_m)
    np.testing.assert_allclose(ex.dose_j_per_m2, plan.predicted.grid_dose_j_per_m2, rtol=1e-9, atol=1e-9)
    t_mid = 0.5 * (p.times_s[10] + p.times_s[11])
    pos, axis, lit = ex.lamp_state_at(t_mid)
    np.testing.assert_allclose(pos, 0.5 * (p.positions_m[10] + p.positions_m[11]), atol=1e-12)
    assert lit
    assert axis[2] < -0.99
