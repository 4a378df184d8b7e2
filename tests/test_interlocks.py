"""UV-C interlocks on the simulated Fetch: a person in the area turns the lamp off at once, resume still passes."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from app.exceptions import InputError
from app.job import JobRequest, execute_job, plan_job
from app.job.interlocks import AreaMonitor, InterlockGuard, InterlockParams, SimulatedIntrusion
from app.job.resume import remainder
from app.robot.fetch import kinematics

STRIP = np.array([[0.5, -0.25, 0.72], [0.7, -0.25, 0.72], [0.7, 0.25, 0.72], [0.5, 0.25, 0.72]])
"""A 0.2 × 0.5 m strip of the demo table, reachable from one base pose (as in test_execution.py)."""


@pytest.fixture(scope="module")
def strip_plan():
    return plan_job(
        None,
        JobRequest(corners_world_m=STRIP, reduction_percent=99.9, pathogen="ebola", base_pose_xy_yaw=(0.0, 0.0, 0.0),
                   cell_m=0.01),
    )  # fmt: skip


def _mid_lamp_on_s(plan) -> float:
    traj = plan.robot.trajectory
    on = np.flatnonzero(traj.lamp_on)
    return float(traj.times_s[on[len(on) // 2]])


def _planned_lamp_on_s(plan) -> float:
    traj = plan.robot.trajectory
    return float(np.sum(np.diff(traj.times_s) * traj.lamp_on[:-1]))


def test_person_walks_in_mid_lane_lamp_off_at_once_resume_passes(strip_plan) -> None:
    """Simulated person mid-lane: lamp off in the same 10 ms step (robot time), resumed run PASSes, dose kept."""
    at_s = _mid_lamp_on_s(strip_plan)
    guard = InterlockGuard(InterlockParams(arming_delay_s=0.05, auto_resume=True),
                           sources=(SimulatedIntrusion(at_s, 0.2),))  # fmt: skip
    res = execute_job(strip_plan, time_scale=math.inf, interlocks=guard).wait()
    assert res is not None
    path = res.executed_path
    on_t = path.times_s[path.lamp_on]
    # The last lamp-on state before the gap is within one 100 Hz step of the person's entry.
    before = on_t[on_t <= at_s + 0.5]
    assert before.max() <= at_s + 0.011
    (interruption,) = [e for e in guard.events if e.kind == "interruption"]
    assert interruption.robot_time_s == pytest.approx(at_s, abs=0.011)
    assert interruption.data is not None
    assert interruption.data["lamp_off_latency_s"] < 0.1
    assert [e.kind for e in guard.events] == ["arming", "start", "interruption", "arming", "resume", "end"]
    assert not res.stopped_early
    v = res.executed.grid_verdict
    assert v.passed
    assert v.min_dose_j_per_m2 >= strip_plan.required_dose_j_per_m2
    assert any("interrupted at robot time" in n for n in res.notes)
    # The resumed part re-runs 1.5 s of the lane with the lamp on (the overlap), nothing more.
    plain = InterlockGuard(InterlockParams(arming_delay_s=0.0))
    execute_job(strip_plan, time_scale=math.inf, interlocks=plain).wait()
    assert guard.lamp_on_s == pytest.approx(plain.lamp_on_s + 1.5, abs=0.05)


def test_wall_clock_detection_turns_the_lamp_off_within_100_ms(strip_plan) -> None:
    """A presence source on another thread (the web button, a ROS topic): run_job returns lamp-off in < 100 ms."""
    monitor = AreaMonitor()
    guard = InterlockGuard(InterlockParams(arming_delay_s=0.1, auto_resume=True), monitor=monitor)
    execution = execute_job(strip_plan, time_scale=4.0, interlocks=guard)
    deadline = time.monotonic() + 30.0
    while not guard.status.lamp_on and time.monotonic() < deadline:
        time.sleep(0.005)
    assert guard.status.lamp_on
    time.sleep(0.3)
    t_robot_at_detection = guard._last_robot_t
    monitor.report("test", "person at the door")
    threading.Timer(0.3, monitor.report, args=("test", None)).start()
    res = execution.wait(60.0)
    assert res is not None
    (latency,) = guard.lamp_off_latencies_s
    assert 0.0 <= latency < 0.1
    path = res.executed_path
    on_t = path.times_s[path.lamp_on]
    # At 4× real time, 100 ms of wall clock is 0.4 s of robot time.
    assert on_t[on_t <= t_robot_at_detection + 1.0].max() <= t_robot_at_detection + 0.4
    assert res.executed.grid_verdict.passed
    assert not res.stopped_early


def test_held_job_waits_for_resume_and_stop_ends_it(strip_plan) -> None:
    """Without auto-resume a held job waits for resume(); Stop while held ends it early with the dose so far."""
    at_s = _mid_lamp_on_s(strip_plan)
    guard = InterlockGuard(InterlockParams(arming_delay_s=0.0), sources=(SimulatedIntrusion(at_s, 0.0),))
    execution = execute_job(strip_plan, time_scale=math.inf, interlocks=guard)
    deadline = time.monotonic() + 30.0
    while guard.status.state != "held" and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    assert guard.status.state == "held"  # clear, but nobody resumed
    assert guard.status.resumable
    execution.stop()
    res = execution.wait(10.0)
    assert res is not None
    assert res.stopped_early
    assert not res.executed.grid_verdict.passed
    assert 0 < res.executed.grid_verdict.max_dose_j_per_m2
    assert guard.events[-1].kind == "stop"
    with pytest.raises(InputError, match="nothing to resume"):
        guard.resume()


def test_lamp_on_limit(strip_plan) -> None:
    """A plan needing more lamp-on time than allowed is refused; a run reaching the limit is stopped."""
    planned = _planned_lamp_on_s(strip_plan)
    with pytest.raises(InputError, match="lamp-on time"):
        execute_job(strip_plan, time_scale=math.inf, interlocks=InterlockGuard(InterlockParams(
            arming_delay_s=0.0, max_lamp_on_s=planned - 1.0))).wait()  # fmt: skip
    # Allowed a little more than planned, the resumed run's 1.5 s overlap reaches the limit.
    guard = InterlockGuard(InterlockParams(arming_delay_s=0.0, max_lamp_on_s=planned + 0.5, auto_resume=True),
                           sources=(SimulatedIntrusion(_mid_lamp_on_s(strip_plan), 0.0),))  # fmt: skip
    res = execute_job(strip_plan, time_scale=math.inf, interlocks=guard).wait()
    assert res is not None
    assert guard.events[-1].kind == "lamp_limit"
    assert guard.lamp_on_s == pytest.approx(planned + 0.5, abs=0.02)
    assert not res.executed.grid_verdict.passed or res.stopped_early


def test_remainder_starts_where_the_robot_stopped(strip_plan) -> None:
    """The resumed trajectory starts at the measured state, lamp off, and then follows the plan from the cut."""
    traj = strip_plan.robot.trajectory
    k = traj.times_s.size // 2
    q_now = traj.q[k] + 0.01
    rest = remainder(traj, float(traj.times_s[k] - traj.times_s[0]), q_now, traj.Ts_world_base[k],
                     velocity_limit=kinematics().velocity_limit)  # fmt: skip
    r = rest.trajectory
    np.testing.assert_allclose(r.q[0], q_now, atol=1e-12)
    n_app = round(rest.lead_in_s / 0.01)
    assert not r.lamp_on[:n_app].any()
    np.testing.assert_allclose(r.q[n_app:], traj.q[k:], atol=1e-12)
    assert rest.plan_from_s == pytest.approx(traj.times_s[k] - traj.times_s[0])
    speed = np.abs(np.diff(r.q[:n_app], axis=0)) / 0.01
    assert np.all(speed <= 0.3 * kinematics().velocity_limit + 1e-9)
    with pytest.raises(InputError, match="outside the plan"):
        remainder(traj, -1.0, q_now, traj.Ts_world_base[k], velocity_limit=kinematics().velocity_limit)
