"""The web app on a Fetch on ROS (the real rosbridge): live robot and heat map, Stop, the connection's news in a tab."""

from __future__ import annotations

import collections
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.geometry import planar_pose
from app.ui.server import UvApp
from app.ui.session import Phase
from tests.app_runner import running_app
from tests.ros_rig import RosRig, SimRobot, start_sim_robot
from tests.viser_ws import WsTab

PATCH = np.array([[0.6, -0.1, 0.72], [0.8, -0.1, 0.72], [0.8, 0.1, 0.72], [0.6, 0.1, 0.72]])
"""A 0.2 × 0.2 m patch of the demo table, covered from the base 10 cm ahead of the origin."""


@pytest.fixture(scope="module")
def robot(ros_rig: RosRig, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimRobot]:
    r = start_sim_robot(ros_rig, tmp_path_factory.mktemp("ui_robot"), "--no-camera")
    yield r
    r.stop()


@pytest.fixture(scope="module")
def ui(ros_rig: RosRig, robot: SimRobot, tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvApp]:
    """The app on the demo scene with ``--robot ws://...`` (the simulated Fetch on ROS stands at the demo's origin)."""
    with running_app("demo", report_root=tmp_path_factory.mktemp("reports"), robot=ros_rig.url) as (_, app):
        yield app
    app.session.backend.close()


def _notifications(t: WsTab) -> list[str]:
    return [m["props"]["body"] for m in t.of_type("NotificationShowMessage")]


def test_run_on_ros_is_live_and_stops(ui: UvApp, ros_rig: RosRig, tmp_path: Path) -> None:
    """Plan, execute on ROS: live robot and heat map at the page's rate, Stop keeps the dose; connection news shown."""
    s = ui.session
    assert s.paced
    tab = WsTab(ui.server.get_port())
    try:
        assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
        s.set_base_pose(planar_pose(0.1, 0.0, 0.0))
        s.set_corners(PATCH)
        tab.click_button(ui.panel.gui_plan)
        assert tab.wait_for(lambda: s.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
        n0 = collections.Counter(m["type"] for m in tab.messages)
        tab.click_button(ui.panel.gui_execute)
        assert tab.wait_for(lambda: s.phase == Phase.EXECUTING)
        execution = s.execution
        assert execution is not None
        assert tab.wait_for(lambda: execution.state.robot_time_s > 5.0, timeout_s=60.0), _notifications(tab)
        pushes0, t0 = s.live_pushes, time.monotonic()
        time.sleep(2.0)
        live_hz = (s.live_pushes - pushes0) / (time.monotonic() - t0)
        sent = collections.Counter(m["type"] for m in tab.messages) - n0
        print("live updates", live_hz, "Hz; messages during the run:", dict(sent))
        assert live_hz >= 5.0
        assert sent["SceneNodeUpdateMessage"] >= 5  # the heat map's image, redrawn as the dose grows
        assert sent["SetPositionMessage"] >= 10  # the robot's base and lamp frames follow the measured pose
        assert execution.state.q is not None
        tab.click_button(ui.panel.gui_stop)
        assert tab.wait_for(lambda: s.phase == Phase.DONE, timeout_s=30.0), _notifications(tab)
        r = s.result
        assert r is not None
        assert r.stopped_early
        assert 0.0 < r.executed.grid_dose_j_per_m2.max()
        assert ui.session.backend.monitor.lamp_on is False
        # The connection's news reaches the page: lost, then reconnected.
        n_notes = len(_notifications(tab))
        ros_rig.kill_bridge()
        assert tab.wait_for(lambda: any("lost" in m for m in _notifications(tab)[n_notes:]), timeout_s=10.0)
        ros_rig.restart_bridge()
        assert tab.wait_for(lambda: any("reconnected" in m for m in _notifications(tab)[n_notes:]), timeout_s=20.0)
    finally:
        tab.close()
