"""A Fetch on ROS through the real roscore + rosbridge_server: scan → plan → execute → report, and the faults.

The robot is our simulated Fetch on ROS (``uvbot sim-robot --ros``, a rospy node with the simulator's physics);
the app talks to it only through rosbridge with roslibpy, as it would to the real robot.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.exceptions import RobotFaultError
from app.job import JobRequest, execute_job, plan_job
from tests.ros_rig import RosRig, SimRobot, start_sim_robot

PATCH = np.array([[0.6, -0.1, 0.72], [0.8, -0.1, 0.72], [0.8, 0.1, 0.72], [0.6, 0.1, 0.72]])
"""A 0.2 × 0.2 m patch of the demo table, covered from one base pose (a ~13 s job)."""
BASE = (0.1, 0.0, 0.0)
"""10 cm ahead of the base at the scan: the run first drives there on /cmd_vel (arm tucked)."""


@pytest.fixture(scope="module")
def sim_fetch(ros_rig: RosRig, tmp_path_factory: pytest.TempPathFactory):
    robot = start_sim_robot(ros_rig, tmp_path_factory.mktemp("sim_fetch"))
    yield robot
    robot.stop()


@pytest.fixture(scope="module")
def fetch(ros_rig: RosRig, sim_fetch: SimRobot):
    from app.job.ros_scene import robot_backend

    backend = robot_backend(ros_rig.url)
    assert backend is not None
    yield backend
    backend.close()


@pytest.fixture(scope="module")
def scanned(fetch):
    """The robot's own scan (head left, ahead, right) as the job's scene, and the strip's plan in it."""
    from app.job.ros_scene import load_job_scene

    scene = load_job_scene("ros", fetch)
    request = JobRequest(corners_world_m=PATCH, reduction_percent=99.9, pathogen="ebola", base_pose_xy_yaw=BASE,
                         drive_along=False, cell_m=0.01)  # fmt: skip
    return scene, _lamp_off_at_the_end(plan_job(scene, request))


def _lamp_off_at_the_end(plan):
    """The plan with its lamp off for the last two samples (20 ms), for both robots alike.

    The simulator keeps the lamp of the last sample on while its lagging joints settle after the trajectory's
    end (up to ~1 s at the last pose), the ROS run switches it off at the end: a plan ending with the lamp on
    would compare the simulator's settling, not the two runs of the plan.
    """
    traj = plan.robot.trajectory
    lamp_on = traj.lamp_on.copy()
    lamp_on[-2:] = False
    robot = dataclasses.replace(plan.robot, trajectory=dataclasses.replace(traj, lamp_on=lamp_on))
    return dataclasses.replace(plan, robot=robot)


def test_job_end_to_end_matches_simulator(fetch, scanned, tmp_path: Path):
    """Scan → plan → execute on ROS → report: the executed dose equals the simulator's for the plan within 2 %."""
    from app.io.report import build_report, write_report

    scene, plan = scanned
    table = scene.cloud.points_m[np.abs(scene.cloud.points_m[:, 2] - 0.72) < 0.01]
    assert len(table) > 10_000  # the scan saw the demo table's top at its height
    on_ros = execute_job(plan, scene=scene, backend=fetch).wait()
    on_sim = execute_job(plan, time_scale=math.inf, scene=scene).wait()
    assert on_ros is not None
    assert on_sim is not None
    assert not on_ros.stopped_early
    assert any("moved from the measured pose" in n for n in on_ros.notes)  # the drive to the job's start
    ros, sim = on_ros.executed.grid_dose_j_per_m2, on_sim.executed.grid_dose_j_per_m2
    print(f"executed dose on ROS / simulator: mean {ros.mean():.2f} / {sim.mean():.2f}, min {ros.min():.2f}"
          f" / {sim.min():.2f} J/m², median cell difference {np.median(np.abs(ros - sim) / sim):.2%}")  # fmt: skip
    assert ros.mean() == pytest.approx(sim.mean(), rel=0.02)
    assert ros.min() == pytest.approx(sim.min(), rel=0.02)
    assert np.median(np.abs(ros - sim) / sim) < 0.02
    assert on_ros.executed.grid_verdict.passed
    # The measured stream is the robot's 100 Hz joint states, stamped by the robot.
    t = on_ros.executed_path.times_s
    assert np.all(np.diff(t) > 0)
    assert len(t) / (t[-1] - t[0]) >= 90.0
    report = write_report(tmp_path / "report", plan, on_ros, build_report(plan, on_ros), images=False)
    expected = build_report(plan, on_sim)
    print("ROS report:", report["verdict"], report["executed"], "simulator:", expected["verdict"], expected["executed"])
    assert report["verdict"] == expected["verdict"]
    for key in ("min_dose_j_per_m2", "mean_dose_j_per_m2"):
        assert report["executed"][key] == pytest.approx(expected["executed"][key], rel=0.02)
    assert (tmp_path / "report" / "report.json").is_file()


def _stop_when(execution, predicate, action) -> threading.Thread:
    """Call action() once predicate(execution.state) holds (polled at 100 Hz in a thread)."""

    def watch() -> None:
        while execution.running or execution.state.robot_time_s == 0.0:
            if predicate(execution.state):
                action()
                return
            time.sleep(0.01)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    return th


def test_runstop_mid_run_keeps_dose_and_says_why(fetch, scanned, sim_fetch: SimRobot, ros_rig: RosRig):
    """Run-stop pressed 6 s in: lamp off, the run ends early with the dose so far and the cause in words."""
    import roslibpy

    scene, plan = scanned
    press = roslibpy.Topic(fetch.bridge.ros, "/sim/runstop", "std_msgs/Bool")
    execution = execute_job(plan, scene=scene, backend=fetch)
    _stop_when(execution, lambda s: s.robot_time_s >= 6.0, lambda: press.publish(roslibpy.Message({"data": True})))
    try:
        with pytest.raises(RobotFaultError, match="run-stop was pressed"):
            execution.wait(timeout_s=60)
        res = execution.result
        assert res is not None
        assert res.stopped_early
        assert 5.5 < res.duration_s < 8.0
        assert 0 < res.executed.grid_dose_j_per_m2.max()  # the lamp was on for the first lane
        assert not res.executed.grid_verdict.passed
        assert any("stopped" in n for n in res.notes)
        time.sleep(0.3)
        assert fetch.monitor.lamp_on is False
    finally:
        press.publish(roslibpy.Message({"data": False}))
        time.sleep(0.5)


def test_rejected_goal_is_reported_in_words(ros_rig: RosRig, scanned, sim_fetch: SimRobot):
    """A goal for another joint set: the controller aborts it; the fault gives the code and the controller's text."""
    from app.ros.backend import RosFetch
    from app.ros.profile import load_profile

    scene, plan = scanned
    # A profile naming the wrong controller: the head's, which controls two other joints.
    profile = dataclasses.replace(load_profile(), arm_action="head_controller/follow_joint_trajectory")
    wrong = RosFetch(ros_rig.url, profile=profile)
    try:
        with pytest.raises(RobotFaultError, match=r"aborted the goal: invalid joints \(-2\): Trajectory goal does not"):
            execute_job(plan, scene=scene, backend=wrong).wait(timeout_s=60)
    finally:
        wrong.close()
    assert sim_fetch.events("goal")[-1]["outcome"] == "aborted"


def test_bridge_killed_mid_run(fetch, scanned, sim_fetch: SimRobot, ros_rig: RosRig):
    """The bridge killed 6 s in: the robot's lamp is off within 1 s, the run keeps every measured state, reconnects."""
    scene, plan = scanned
    execution = execute_job(plan, scene=scene, backend=fetch)
    killed: list[float] = []

    def kill() -> None:
        killed.append(time.time())
        ros_rig.kill_bridge()

    _stop_when(execution, lambda s: s.robot_time_s >= 6.0, kill)
    try:
        with pytest.raises(RobotFaultError, match=r"connection to .* was lost"):
            execution.wait(timeout_s=60)
        res = execution.result
        assert res is not None
        assert res.stopped_early
        # Nothing lost: the measured path runs up to the kill (the last states before it arrived).
        assert res.executed_path.times_s[-1] == pytest.approx(execution.state.robot_time_s, abs=1e-6)
        assert 5.9 < res.executed_path.times_s[-1] < 6.6
        assert res.executed.grid_dose_j_per_m2.max() > 0
        deadline = time.monotonic() + 3.0  # the run ended at once; the robot's lamp node acts 0.5 s later
        while time.monotonic() < deadline and sim_fetch.events("lamp")[-1]["on"]:
            time.sleep(0.05)
        lamp = sim_fetch.events("lamp")
        assert lamp[-1]["on"] is False
        print(f"lamp off {lamp[-1]['wall_s'] - killed[0]:.2f} s after the bridge was killed")
        assert 0 < lamp[-1]["wall_s"] - killed[0] < 1.0
    finally:
        ros_rig.restart_bridge()
    assert fetch.bridge.wait_connected(15.0)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and fetch.monitor.latest.received_s < time.time() - 0.2:
        time.sleep(0.05)
    assert fetch.monitor.latest.received_s > time.time() - 0.5  # the joint states flow again
    assert any("reconnected" in m for _, m in fetch.bridge.events)
