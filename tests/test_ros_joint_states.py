"""Joint states through the real rosbridge at 100 Hz, with the arm's joints split over two messages of one stamp."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.robot.backend import MeasuredState
from app.robot.kinematics import INITIAL_POSE
from app.robot.trajectory import JointTrajectory
from tests.ros_rig import RosRig, SimRobot, start_sim_robot


@pytest.fixture(scope="module")
def split_robot(ros_rig: RosRig, tmp_path_factory: pytest.TempPathFactory):
    robot = start_sim_robot(ros_rig, tmp_path_factory.mktemp("split"), "--split", "halves", "--no-camera")
    yield robot
    robot.stop()


def _hold(q: np.ndarray, duration_s: float) -> JointTrajectory:
    """Stand still at q (base at the world's origin), lamp off."""
    n = int(duration_s / 0.01) + 1
    return JointTrajectory(times_s=np.arange(n, dtype=np.float64) * 0.01, q=np.tile(q, (n, 1)), qd=np.zeros((n, 8)),
                           Ts_world_base=np.tile(np.eye(4), (n, 1, 1)), lamp_on=np.zeros(n, bool),
                           lamp_speed_m_per_s=np.zeros(n), part_index=np.zeros(n, np.int64))  # fmt: skip


def test_subsets_merge_into_complete_states_at_100_hz(ros_rig: RosRig, split_robot: SimRobot):
    """Arm joints in two messages (plus the gripper's): the run's measured states are complete, ordered, ≥ 95 Hz."""
    from app.ros.backend import RosFetch

    fetch = RosFetch(ros_rig.url)
    try:
        states: list[MeasuredState] = []
        outcome = fetch.run_job(_hold(np.asarray(INITIAL_POSE), 3.0), on_state=states.append)
    finally:
        fetch.close()
    assert not outcome.stopped, outcome.fault
    t = np.array([s.t_s for s in states])
    q = np.array([s.q for s in states])
    assert np.all(np.diff(t) > 0)
    rate_hz = (len(t) - 1) / (t[-1] - t[0])
    print(f"measured states through rosbridge: {rate_hz:.1f} Hz over {t[-1] - t[0]:.1f} s")
    assert rate_hz >= 95.0
    np.testing.assert_allclose(q, np.tile(INITIAL_POSE, (len(q), 1)), atol=1e-9)  # every joint, every state
    assert np.median(np.diff(t)) == pytest.approx(0.01, abs=1e-3)


def test_robot_check_reports_topics_rate_and_runstop(ros_rig: RosRig, split_robot: SimRobot, capsys):
    """`uvbot robot check`: every topic of the profile found with its type, ~100 Hz joint states, run-stop released."""
    import json

    from app.cli import main

    assert main(["robot", "check", "--robot", ros_rig.url, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"]
    assert report["missing"] == []
    assert report["joint_state_rate_hz"] >= 90.0
    assert report["runstopped"] is False
    assert report["topics"]["/joint_states"]["found"] == "sensor_msgs/JointState"


def test_an_error_in_the_dose_stream_stops_the_robot_and_is_raised(ros_rig: RosRig, split_robot: SimRobot):
    """on_state raising (a fault of the job layer) 0.5 s in: the run stops at once, goal cancelled, the error raised."""
    from app.ros.backend import RosFetch

    fetch = RosFetch(ros_rig.url)
    states: list[MeasuredState] = []

    def on_state(s: MeasuredState) -> None:
        states.append(s)
        if len(states) == 50:
            raise RuntimeError("accumulator failed")

    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match="accumulator failed"):
            fetch.run_job(_hold(np.asarray(INITIAL_POSE), 10.0), on_state=on_state)
    finally:
        fetch.close()
    assert time.monotonic() - t0 < 5.0
    assert len(states) == 50
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and split_robot.events("goal")[-1]["outcome"] != "preempted":
        time.sleep(0.05)
    assert split_robot.events("goal")[-1]["outcome"] == "preempted"


def test_joint_states_that_stop_end_the_run(ros_rig: RosRig, split_robot: SimRobot):
    """The robot's joint states stop 1 s into a run: the run ends within the timeout, stopped, saying why."""
    from app.ros.backend import RosFetch

    fetch = RosFetch(ros_rig.url)
    states: list[MeasuredState] = []

    def on_state(s: MeasuredState) -> None:
        states.append(s)
        if len(states) == 100:
            split_robot.stop()

    t0 = time.monotonic()
    try:
        outcome = fetch.run_job(_hold(np.asarray(INITIAL_POSE), 10.0), on_state=on_state)
    finally:
        fetch.close()
    assert outcome.stopped
    assert outcome.fault is not None
    assert "no joint state on /joint_states for 0.5 s" in outcome.fault
    assert time.monotonic() - t0 < 5.0
    assert states[-1].t_s == pytest.approx(outcome.duration_s + states[0].t_s, abs=1e-6)
