"""Watching a simulated job faster than real time, and the page's first view (a real server, websocket tabs)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from app import job
from app.exceptions import InputError
from app.ui.panel import PLAN_HINT_NO_CORNERS
from app.ui.server import UvApp
from app.ui.session import SPEED_CHOICES, Phase
from tests.app_runner import running_app
from tests.viser_ws import WsTab

REGION_XY_M = ((0.60, -0.05), (0.75, -0.05), (0.75, 0.05), (0.60, 0.05))
"""A 15 × 10 cm patch of the demo table (a short job)."""
TABLE_Z_M = 0.72


@pytest.fixture(scope="module")
def ui(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvApp]:
    """One app on the demo scene for the module."""
    with running_app("demo", report_root=tmp_path_factory.mktemp("reports")) as (_, app):
        yield app


def _corners() -> np.ndarray:
    return np.array([[x, y, TABLE_Z_M] for x, y in REGION_XY_M])


def test_first_view_looks_at_the_table_and_the_robot(ui: UvApp) -> None:
    """A new tab's camera looks at a point between the robot and the table, from behind and above the robot."""
    cam = ui.server.initial_camera
    look_at, position = np.asarray(cam.look_at), np.asarray(cam.position)
    assert 0.2 < look_at[0] < 1.0
    assert abs(look_at[1]) < 0.3
    assert 0.4 < look_at[2] < 0.9
    assert position[0] < 0.0
    assert position[2] > 1.2
    assert np.linalg.norm(position - look_at) < 5.0  # not the whole room from afar


def test_plan_disabled_says_why_and_suggested_corners_enable_it(ui: UvApp) -> None:
    """Without corners "Plan path" is disabled, its hint saying click "Suggested corners"; with them it is enabled."""
    ui.session.set_corners(np.zeros((0, 3)))
    assert ui.panel.gui_plan.disabled
    assert "Suggested corners" in PLAN_HINT_NO_CORNERS
    assert ui.panel.gui_plan.hint == PLAN_HINT_NO_CORNERS
    ui._suggest()
    assert not ui.panel.gui_plan.disabled
    assert ui.panel.gui_plan.hint != PLAN_HINT_NO_CORNERS


def test_speed_choice_from_a_tab_sets_the_sessions_time_scale(ui: UvApp) -> None:
    """Picking ×20 in a tab's dropdown sets the session's time scale; an unknown factor is refused by name."""
    tab = WsTab(ui.server.get_port())
    try:
        assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
        tab.set_value(ui.panel.gui_speed, "×20")
        assert tab.wait_for(lambda: ui.session.time_scale == 20.0)
        tab.set_value(ui.panel.gui_speed, "×1")
        assert tab.wait_for(lambda: ui.session.time_scale == 1.0)
    finally:
        tab.close()
    with pytest.raises(InputError, match="×7 not offered"):
        ui.session.set_time_scale(7.0)
    assert SPEED_CHOICES == (1.0, 5.0, 20.0)


def test_real_robot_runs_at_x1_only(ui: UvApp) -> None:
    """With a paced (real) robot the speed choice is refused and the dropdown disabled."""
    s = ui.session
    s.paced = True
    try:
        with pytest.raises(InputError, match="real robot runs at ×1"):
            s.set_time_scale(20.0)
        s.set_time_scale(1.0)
        assert ui.panel.gui_speed.disabled
    finally:
        s.paced = False
        s.set_time_scale(1.0)
    assert not ui.panel.gui_speed.disabled


def _run(ui: UvApp, scale: float) -> tuple[np.ndarray, float, int]:
    """Execute the planned patch at ``scale`` through the session: (executed dose, wall time [s], live pushes)."""
    s = ui.session
    s.set_time_scale(scale)
    pushes = s.live_pushes
    t0 = time.monotonic()
    s.execute()
    assert s.wait_idle(120.0)
    wall = time.monotonic() - t0
    assert s.phase == Phase.DONE
    assert s.result is not None
    dose = np.asarray(s.result.executed.grid_dose_j_per_m2)
    s.set_corners(_corners())  # back to planned for the next run
    s.make_plan()
    return dose, wall, s.live_pushes - pushes


def test_x20_gives_the_dose_of_x1_faster_with_the_heat_map_at_5_hz(ui: UvApp) -> None:
    """A short job at ×20 delivers ×1's executed dose within 0.5 % in less wall time, heat map pushed ≥ 5 Hz."""
    s = ui.session
    s.set_corners(_corners())
    plan = s.make_plan()
    duration = plan.planned_duration_s
    d1, wall1, _ = _run(ui, 1.0)
    d20, wall20, pushes20 = _run(ui, 20.0)
    assert wall1 >= 0.95 * duration
    # ×20 runs as fast as the dose can be integrated live (the real-surface map with its shadow tests): on this
    # shared 2-core machine that is ~2-10x real time, so only "faster" is asserted; the dose is what must agree.
    assert wall20 < wall1
    assert pushes20 / wall20 >= 5.0
    inside = plan.predicted.grid.region_mask
    assert np.max(np.abs(d20[inside] - d1[inside])) <= 0.005 * np.max(d1[inside])
    assert d20[inside].min() == pytest.approx(d1[inside].min(), rel=0.005)
    fast = job.execute_job(plan, time_scale=math.inf, scene=ui.scene).wait()
    assert fast is not None
    assert np.asarray(fast.executed.grid_dose_j_per_m2)[inside].min() == pytest.approx(d1[inside].min(), rel=0.005)
