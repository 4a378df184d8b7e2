"""UV-C presence on ROS through the real rosbridge: the presence topic and new base-laser returns hold the area."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.exceptions import InputError
from app.job.interlocks import AreaMonitor
from app.ros.presence import new_returns
from tests.ros_rig import RosRig


def test_new_returns_are_near_and_nearer_than_the_empty_room():
    """A beam is new only within the radius and margin nearer than the baseline; inf/NaN baselines are far."""
    base = np.array([3.0, 3.0, np.inf, 0.5, np.nan, 2.0])
    scan = np.array([0.8, 2.95, 0.9, 0.45, np.nan, 1.5])
    new = new_returns(base, scan, radius_m=1.0, margin_m=0.15)
    np.testing.assert_array_equal(new, [True, False, True, False, False, False])
    assert not new_returns(base, scan[:3], radius_m=1.0, margin_m=0.15).any()  # another laser: nothing compared


def test_profile_refuses_a_negative_laser_radius(tmp_path):
    from app.ros.profile import load_profile

    f = tmp_path / "p.toml"
    f.write_text("[safety]\nlaser_radius_m = -1.0\n")
    with pytest.raises(InputError, match=r"laser_radius_m = -1\.0"):
        load_profile(f)


def _wait(pred, timeout_s: float) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(0.005)
    raise AssertionError("timed out")


def test_presence_topic_and_base_laser_through_the_bridge(ros_rig: RosRig):
    """Publishing True on /uvbot/presence and a person 0.7 m away on /base_scan hold the area; clearing releases."""
    import dataclasses

    from app.ros.bridge import RosBridge
    from app.ros.presence import RosAreaWatch
    from app.ros.profile import load_profile

    profile = dataclasses.replace(load_profile(), laser_radius_m=1.5)
    watcher_bridge, peer = RosBridge(ros_rig.url), RosBridge(ros_rig.url)
    monitor = AreaMonitor()
    watch = RosAreaWatch(watcher_bridge, profile, monitor.report).start()
    try:
        assert watcher_bridge.wait_connected(10.0)
        assert peer.wait_connected(10.0)
        time.sleep(1.0)  # rosbridge wires the subscription to the peer's advertisement

        def scan(ranges: list[float]) -> dict:
            return {"header": {"frame_id": "laser_link"}, "angle_min": -1.5, "angle_max": 1.5,
                    "angle_increment": 3.0 / (len(ranges) - 1), "range_min": 0.05, "range_max": 25.0,
                    "ranges": ranges, "intensities": []}  # fmt: skip

        empty = [4.0] * 61
        peer.publish(profile.presence, "std_msgs/Bool", {"data": True})
        dt = _wait(lambda: monitor.cause is not None, 5.0)
        assert "presence" in monitor.cause  # type: ignore[operator]
        print(f"presence topic → area held in {dt * 1000:.0f} ms")
        peer.publish(profile.presence, "std_msgs/Bool", {"data": False})
        _wait(lambda: monitor.cause is None, 5.0)

        for _ in range(3):  # the first scan is the empty room
            peer.publish(profile.laser_scan, "sensor_msgs/LaserScan", scan(empty))
            time.sleep(0.1)
        assert monitor.cause is None
        person = list(empty)
        person[28:33] = [0.7] * 5
        peer.publish(profile.laser_scan, "sensor_msgs/LaserScan", scan(person))
        _wait(lambda: monitor.cause is not None, 5.0)
        assert monitor.cause is not None
        assert "0.70 m" in monitor.cause
        assert "5 beams" in monitor.cause
        peer.publish(profile.laser_scan, "sensor_msgs/LaserScan", scan(empty))
        _wait(lambda: monitor.cause is None, 5.0)
    finally:
        watch.close()
        watcher_bridge.close()
        peer.close()
