"""Choosing the robot of a job: 'sim' or ws://HOST:PORT; a ROS scan needs a ROS robot; wrong addresses in words."""

from __future__ import annotations

import pytest

from app.exceptions import InputError, RobotFaultError
from app.job.ros_scene import load_job_scene, robot_backend


def test_sim_is_the_default_robot():
    """'sim' gives no backend: the job makes its simulated Fetch."""
    assert robot_backend("sim") is None


@pytest.mark.parametrize("address", ["http://robot:9090", "robot:9090", "tcp://1.2.3.4:9090"])
def test_other_addresses_are_refused(address: str):
    """Anything but 'sim' or ws://HOST:PORT is an input error naming both forms."""
    with pytest.raises(InputError, match="use 'sim' or ws://HOST:PORT"):
        robot_backend(address)


def test_profile_without_ros_robot_is_refused():
    """--robot-profile alone (on the simulator) is an input error."""
    with pytest.raises(InputError, match="applies to a robot on ROS"):
        robot_backend("sim", "assets/robot_profiles/fetch_ros1.toml")


def test_ros_scene_needs_a_ros_robot():
    """--scene ros without --robot ws://... says what to add."""
    with pytest.raises(InputError, match="add --robot ws://HOST:PORT"):
        load_job_scene("ros", None)


def test_nobody_at_the_address_is_a_fault_in_words():
    """A ws:// address where no rosbridge answers: a RobotFaultError naming the address and what to check."""
    from app.ros.profile import load_profile

    assert load_profile().connect_timeout_s > 0
    with pytest.raises(RobotFaultError, match=r"no rosbridge answers at ws://127.0.0.1:9 .*rosbridge_websocket"):
        robot_backend("ws://127.0.0.1:9")
