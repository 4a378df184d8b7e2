"""The web app without a browser: a real ViserServer driven by websocket tabs that send what the page sends."""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from viser import _messages

from app import job
from app.cancel import raise_if_cancelled
from app.sensors.sim_bar import sensor_bar_on_region
from app.ui.ahead import request_key
from app.ui.server import PATH_NODE, PATH_RGB, TRANSFER_NODE, TRANSFER_RGB, UvApp
from app.ui.session import Phase, PreviewAhead
from app.world.demo_scene import DemoSceneParams
from tests.app_runner import running_app
from tests.viser_ws import WsTab

TABLE = DemoSceneParams()
REGION_XY_M = ((0.55, -0.10), (0.85, -0.10), (0.85, 0.10), (0.55, 0.10))
"""A 30 × 20 cm patch of the demo table between the mug and the box."""


@pytest.fixture(scope="module")
def ui(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvApp]:
    """One app on the demo scene for the module (the scene's simulated scan takes a few seconds)."""
    with running_app("demo", report_root=tmp_path_factory.mktemp("reports")) as (_, app):
        yield app


@pytest.fixture
def tab(ui: UvApp) -> Iterator[WsTab]:
    """A fresh tab on an idle session."""
    if ui.session.phase == Phase.EXECUTING:
        ui.session.stop()
        ui.session.wait_idle(10.0)
    ui.session.set_corners(np.zeros((0, 3)))
    t = WsTab(ui.server.get_port())
    assert t.wait_for(lambda: len(t.of_type("GuiButtonMessage")) > 5)
    yield t
    t.close()


def _click_down_at(t: WsTab, x: float, y: float) -> None:
    """A click whose camera ray goes straight down through (x, y)."""
    t.click_scene((x, y, 2.0), (0.0, 0.0, -1.0))


def _notifications(t: WsTab) -> list[str]:
    return [m["props"]["body"] for m in t.of_type("NotificationShowMessage")]


def _place_region(ui: UvApp, t: WsTab) -> None:
    for i, (x, y) in enumerate(REGION_XY_M):  # one click after the other, as a person clicks
        _click_down_at(t, x, y)
        assert t.wait_for(lambda i=i: len(ui.session.corners) == i + 1)


def test_click_on_table_drops_corner_on_its_surface(ui: UvApp, tab: WsTab) -> None:
    """A click ray through the table top puts a corner at the table's height (0.72 m, within the scan noise)."""
    _click_down_at(tab, 0.7, -0.05)
    assert tab.wait_for(lambda: len(ui.session.corners) == 1)
    c = ui.session.corners[0]
    assert c[2] == pytest.approx(TABLE.table_height_m, abs=0.01)
    assert np.hypot(c[0] - 0.7, c[1] + 0.05) < 0.02


def test_click_into_empty_space_is_a_notification(ui: UvApp, tab: WsTab) -> None:
    """A click that hits no cloud point shows a notification in that tab and adds nothing."""
    tab.click_scene((0.7, 0.0, 1.0), (0.0, 0.0, 1.0))
    assert tab.wait_for(lambda: any("no point of the cloud" in b for b in _notifications(tab)))
    assert ui.session.corners == []


def test_dragging_a_handle_moves_the_corner(ui: UvApp, tab: WsTab) -> None:
    """A transform-controls drag of corner 1 moves the session's corner 1 to the dropped position."""
    _click_down_at(tab, 0.7, -0.05)
    assert tab.wait_for(lambda: len(ui.session.corners) == 1)
    tab.drag_handle("/corners/c0", (0.75, -0.02, 0.72))
    assert tab.wait_for(lambda: np.allclose(ui.session.corners[0], (0.75, -0.02, 0.72)))


def test_rate_choice_sets_required_dose(ui: UvApp, tab: WsTab) -> None:
    """99.9 % of Ebola Sudan (k = 0.0867 m²/J) needs −ln(0.001)/0.0867 = 79.7 J/m² (the paper: 79)."""
    tab.click_button(ui.panel.gui_rate, "99.9 %")
    expected = -math.log(1e-3) / 0.0867
    assert tab.wait_for(lambda: ui.session.settings.reduction_percent == 99.9)
    assert ui.session.settings.required_dose_j_per_m2 == pytest.approx(expected, rel=1e-9)
    assert f"{expected:.1f} J/m²" in ui.panel.gui_dose_text.content


def test_bad_corners_plan_is_a_notification_and_app_lives_on(ui: UvApp, tab: WsTab) -> None:
    """Planning three collinear corners shows the RegionError in the page; the next click still works."""
    for i, x in enumerate((0.6, 0.7, 0.8)):
        _click_down_at(tab, x, 0.0)
        assert tab.wait_for(lambda i=i: len(ui.session.corners) == i + 1)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: any("collinear" in b for b in _notifications(tab)))
    assert ui.session.phase == Phase.IDLE
    tab.click_button(ui.panel.gui_remove_last)
    assert tab.wait_for(lambda: len(ui.session.corners) == 2)


def test_new_tab_sees_corners_and_settings(ui: UvApp, tab: WsTab) -> None:
    """A tab opened after corners were placed receives their handles and the region's status line."""
    _place_region(ui, tab)
    late = WsTab(ui.server.get_port())
    try:
        names = lambda: {m["name"] for m in late.of_type("TransformControlsMessage")}  # noqa: E731
        assert late.wait_for(lambda: {f"/corners/c{i}" for i in range(4)} <= names())
        assert late.wait_for(lambda: any("plane RMS" in str(m) for m in late.messages)), (
            ui.panel.gui_region_text.content
        )
    finally:
        late.close()


def test_plan_execute_with_tab_closed_midway_then_approve(ui: UvApp, tab: WsTab, tmp_path: Path) -> None:
    """Plan, execute (first tab closed midway: the run goes on), a new tab sees the live dose, approve writes it."""
    _place_region(ui, tab)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    plan = ui.session.plan
    ui.session.time_scale = plan.planned_duration_s / 3.0  # a ~3 s run
    tab.click_button(ui.panel.gui_execute)
    assert tab.wait_for(lambda: ui.session.phase == Phase.EXECUTING)
    tab.close()
    watcher = WsTab(ui.server.get_port())
    try:
        assert watcher.wait_for(lambda: ui.session.phase == Phase.DONE, timeout_s=60.0)
        heat = [m for m in watcher.messages if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/dose/heatmap"]
        assert len(heat) >= 5
        times = np.array([t for t, _ in watcher.frames])
        assert len(times) > 5
        maps = ui.session.result.executed
        v = maps.verdict
        # The fraction recomputed from the executed map's own arrays: the area of the region's samples ≥ D_req.
        on_surface = maps.surface_verdict is not None
        samples = maps.surface if on_surface else maps.grid
        dose = maps.surface_dose_j_per_m2 if on_surface else maps.grid_dose_j_per_m2
        assert samples is not None
        assert dose is not None
        m, area = samples.region_mask, samples.area_m2
        covered = m & (dose >= plan.required_dose_j_per_m2)
        assert v.coverage_fraction == pytest.approx(area[covered].sum() / area[m].sum(), rel=1e-12)
        # A whole run doses every cell of the plane grid (no shadows there: the planner's own guarantee).
        assert maps.grid_verdict.coverage_fraction == 1.0
        watcher.click_button(ui.panel.gui_approve)
        # The tab's first decision asks the operator's name (app/ui/safety_panel.py), as the page would show it.
        assert watcher.wait_for(lambda: ui.safety.dialog is not None and ui.safety.dialog["kind"] == "operator")
        watcher.set_value(ui.safety.dialog["text"], "A. Supervisor")
        watcher.click_button(ui.safety.dialog["ok"])
        assert watcher.wait_for(lambda: ui.session.phase == Phase.APPROVED, timeout_s=20.0)
    finally:
        watcher.close()
    assert ui.session.decision is not None
    out = ui.session.decision.report_dir
    report = json.loads((out / "report.json").read_text())
    assert report["supervisor"]["decision"] == "approved"
    assert any(p.suffix == ".png" for p in out.iterdir())


def test_plan_sends_the_lanes_then_the_plan_as_one_colour_lines(ui: UvApp, tab: WsTab) -> None:
    """The Plan button sends the lanes' preview, then the plan; lanes and lamp-off moves are one-colour lines.

    The lamp-on lanes fly at the table's height + the working height (0.72 + 0.30 m, within 1 cm: the arm's
    lane changes are joint moves, along which the lamp rises or dips by a few mm); the plan's shadow passes
    fly lower; the app's timing record counts the segments it sent.
    """
    _place_region(ui, tab)
    n0 = len(tab.of_type("LineSegmentsMessage"))
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    new = lambda: tab.of_type("LineSegmentsMessage")[n0:]  # noqa: E731
    assert tab.wait_for(lambda: any(m["name"] == TRANSFER_NODE for m in new()), timeout_s=60.0)
    lanes = [m for m in new() if m["name"] == PATH_NODE]
    t = ui.plan_timing
    assert t is not None
    assert t.preview_sent_at_s is not None
    assert t.plan_sent_at_s is not None
    assert t.received_at_s <= t.preview_sent_at_s <= t.plan_sent_at_s
    # The preview, then the plan's. viser drops a node's message that a newer one for the same node replaces
    # before it is sent (its buffer's redundancy key): on a loaded machine the preview's can be (the app flushes
    # it at once; seen once in a full CI run). The app sent it all the same (the timing above).
    assert len(lanes) in (1, 2)
    if len(lanes) == 1:
        lanes = [None, *lanes]
    working_z_m = TABLE.table_height_m + ui.session.settings.height_m
    at_height: dict[str, int] = {}
    for m, segments, which in zip(lanes, (t.preview_segments, t.plan_segments), ("preview", "plan"), strict=True):
        if m is None:
            continue
        pts = m["props"]["points"].reshape(-1, 2, 3)
        assert len(pts) == segments > 10
        assert tuple(m["props"]["colors"]) == PATH_RGB
        on_lane = np.all(np.abs(pts[..., 2] - working_z_m) < 0.01, axis=1)
        at_height[which] = int(on_lane.sum())
        # Off the working height only the plan's shadow passes, which tilt the lamp closer to the table.
        assert np.all(pts[~on_lane][..., 2] < working_z_m)
    if "preview" in at_height:
        assert at_height["preview"] == t.preview_segments  # the preview is the lanes alone
    assert at_height["plan"] > 10  # the plan flies its lanes at the working height too
    if ui.session.plan is not None and not any("shadow pass" in n for n in ui.session.plan.notes):
        assert at_height["plan"] == t.plan_segments
    moves = [m for m in new() if m["name"] == TRANSFER_NODE][-1]
    assert tuple(moves["props"]["colors"]) == TRANSFER_RGB


def test_preview_is_computed_before_the_click(ui: UvApp, tab: WsTab, monkeypatch: pytest.MonkeyPatch) -> None:
    """Placing the corners has the lanes' preview computed in the background; the click only shows it.

    What the click shows is the core's preview for exactly that request (same lane samples).
    """
    calls: list[str] = []

    def preview_path(*args, **kwargs):
        calls.append(threading.current_thread().name)
        return real_preview_path(*args, **kwargs)

    real_preview_path = job.preview_path
    monkeypatch.setattr(job, "preview_path", preview_path)
    _place_region(ui, tab)
    assert tab.wait_for(lambda: "uvbot-preview" in calls)
    # The background thread may still be on the three-corner preview when the fourth corner lands (the
    # survey's 940 000-point cloud makes each ~0.5–2 s): the click comes once the current one is ready.
    assert tab.wait_for(ui.session.preview_ready, timeout_s=30.0)
    shown: list = []
    ui.session.subscribe(lambda topic: shown.append(ui.session.preview) if topic.value == "preview" else None)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    assert set(calls) == {"uvbot-preview"}  # nothing computed in the click's callback
    expected = real_preview_path(ui.scene, ui.session.request())
    assert np.array_equal(shown[0].positions_m, expected.positions_m)


def test_plan_is_made_before_the_click(ui: UvApp, tab: WsTab, monkeypatch: pytest.MonkeyPatch) -> None:
    """Placing the corners has the full plan made in the background; the click only draws it.

    The plan the click shows is the core's plan of exactly that request (the same doses).
    """
    calls: list[tuple[str, bytes]] = []

    def plan_job(scene, request):
        calls.append((threading.current_thread().name, request.corners_world_m.tobytes()))
        return real_plan_job(scene, request)

    real_plan_job = job.plan_job
    monkeypatch.setattr(job, "plan_job", plan_job)
    _place_region(ui, tab)
    # Another test may have planned these corners already (that plan is kept): drag one 2 mm, a new request.
    ui.session.move_corner(0, ui.session.corners[0] + np.array([0.002, 0.0, 0.0]))
    assert tab.wait_for(ui.session.plan_ready, timeout_s=120.0)
    request = ui.session.request()
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    final = [name for name, corners in calls if corners == request.corners_world_m.tobytes()]
    assert final == ["uvbot-plan-ahead"]  # made once, ahead of the click, nothing in the click's callback
    shown = ui.session.plan
    assert shown is not None
    fresh = real_plan_job(ui.scene, request)
    assert np.array_equal(shown.predicted.grid_dose_j_per_m2, fresh.predicted.grid_dose_j_per_m2)
    assert shown.predicted.surface_dose_j_per_m2 is not None
    assert fresh.predicted.surface_dose_j_per_m2 is not None
    np.testing.assert_allclose(shown.predicted.surface_dose_j_per_m2, fresh.predicted.surface_dose_j_per_m2, atol=1e-9)
    assert shown.planned_duration_s == fresh.planned_duration_s


def test_moving_a_corner_cancels_the_plan_in_flight(ui: UvApp, tab: WsTab) -> None:
    """A corner moved while the old corners' plan is being made: that plan stops, the new one is made."""
    _place_region(ui, tab)
    ui.session.move_corner(1, ui.session.corners[1] + np.array([0.003, 0.0, 0.0]))  # not planned by another test
    ahead = ui.session._plans  # the web app's look-ahead, watched from outside
    before = ahead.cancelled
    old = ui.session.request()
    key = request_key(old)
    in_flight = lambda: ahead._busy is not None and ahead._busy[0] == key  # noqa: E731
    assert tab.wait_for(lambda: in_flight() or ahead.ready(old), timeout_s=30.0)
    if ahead.ready(old):
        pytest.skip("the machine planned the region before the corner could move")
    ui.session.move_corner(0, ui.session.corners[0] + np.array([0.01, 0.0, 0.0]))
    assert tab.wait_for(ui.session.plan_ready, timeout_s=120.0)
    assert ahead.cancelled == before + 1
    assert not ahead.ready(old)


def test_a_click_waiting_for_its_plan_leaves_the_page_working(
    ui: UvApp, tab: WsTab, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While a click waits for its plan, the menu still answers; a plan the changed request made stale is refused.

    The plan is held here until released (a scan's first plan on an empty disk cache takes a minute): the rate
    chosen meanwhile reaches the session at once (it used to wait for the plan behind the session's lock), and
    the click then says that the request changed instead of showing the plan of the old one.
    """
    release = threading.Event()
    entered = threading.Event()
    plan = object()

    def held_plan(scene, request):
        entered.set()
        release.wait(30.0)
        raise_if_cancelled()  # the changed request cancelled this one: it is planned again, for the click
        return plan

    monkeypatch.setattr(job, "plan_job", held_plan)
    for i, (x, y) in enumerate(REGION_XY_M):  # 1 cm off the other tests' region: its plan is kept by no one
        _click_down_at(tab, x, y + 0.01)
        assert tab.wait_for(lambda i=i: len(ui.session.corners) == i + 1)
    assert entered.wait(10.0)  # made ahead of the click, held
    clicked_at = len(_notifications(tab))
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: "Planning the lanes" in ui.panel.gui_plan_hint.content)  # the click waits
    assert "shadow model" not in ui.panel.gui_plan_hint.content  # built: this plan does not wait for it
    tab.click_button(ui.panel.gui_rate, "99.99 %")
    try:
        assert tab.wait_for(lambda: ui.session.settings.reduction_percent == 99.99, timeout_s=5.0)
    finally:
        release.set()
    assert tab.wait_for(lambda: any("changed while the plan was made" in b for b in _notifications(tab)[clicked_at:]))
    assert ui.session.phase == Phase.IDLE
    assert ui.session.plan is None
    assert tab.wait_for(lambda: ui.panel.gui_plan_hint.content == "")
    tab.click_button(ui.panel.gui_rate, "99.9 %")  # the module's other tests expect the default rate
    assert tab.wait_for(lambda: ui.session.settings.reduction_percent == 99.9)


def test_preview_ahead_keeps_only_the_latest_request() -> None:
    """A ready preview is taken; another request's is not; a failed one is not kept."""

    def corners(x: float) -> np.ndarray:
        return np.array([[x, 0.0, 0.7], [x + 0.3, 0.0, 0.7], [x + 0.3, 0.2, 0.7], [x, 0.2, 0.7]])

    def request(x: float) -> job.JobRequest:
        return job.JobRequest(corners_world_m=corners(x), reduction_percent=99.9, k_m2_per_j=0.0867)

    def compute(r: job.JobRequest) -> float:
        if r.corners_world_m[0, 0] < 0:
            raise ValueError("bad corners")
        return float(r.corners_world_m[0, 0])

    ahead = PreviewAhead(compute)
    try:
        ahead.want(request(0.5))
        assert ahead.take(request(0.5)) == 0.5  # waits for the queued request
        assert ahead.take(request(0.6), timeout_s=0.1) is None
        ahead.want(request(-1.0))
        assert ahead.take(request(-1.0), timeout_s=1.0) is None
        assert ahead.take(request(0.5), timeout_s=0.1) == 0.5  # the failure did not replace the good one
    finally:
        ahead.close()


def test_stop_ends_the_run_early_and_keeps_the_dose(ui: UvApp, tab: WsTab) -> None:
    """Stop mid-run ends the run early (result says so, coverage below the plan's); Touch up raises the coverage."""
    _place_region(ui, tab)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    ui.session.time_scale = ui.session.plan.planned_duration_s / 6.0
    tab.click_button(ui.panel.gui_execute)
    assert tab.wait_for(lambda: ui.session.phase == Phase.EXECUTING)
    assert tab.wait_for(lambda: ui.session.execution.state.progress_fraction > 0.2, timeout_s=30.0)
    tab.click_button(ui.panel.gui_stop)
    assert tab.wait_for(lambda: ui.session.phase == Phase.DONE, timeout_s=30.0)
    r = ui.session.result
    assert r.stopped_early
    executed = r.executed.grid_dose_j_per_m2
    assert 0.0 < executed.max()
    assert r.executed.verdict.coverage_fraction < ui.session.plan.predicted.verdict.coverage_fraction
    tab.click_button(ui.panel.gui_touch_up)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    # The touch-up's prediction (earlier dose + the new pass) covers more than the stopped run did.
    assert ui.session.plan.predicted.verdict.coverage_fraction > r.executed.verdict.coverage_fraction


def test_fault_mid_run_shows_the_dose_and_a_message(ui: UvApp, tab: WsTab, robot_fault) -> None:
    """A robot fault mid-run: the page gets one plain message naming it, the session keeps the dose.

    The fault is injected after 20 joint-state batches with the lamp on; the delivered dose becomes a
    stopped-early result, and Touch up starts from it.
    """
    robot_fault("arm driver: joint 3 over current")
    _place_region(ui, tab)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    n0 = len(_notifications(tab))
    tab.click_button(ui.panel.gui_execute)
    assert tab.wait_for(lambda: ui.session.phase == Phase.DONE, timeout_s=60.0), _notifications(tab)
    r = ui.session.result
    assert r.stopped_early
    assert 0.0 < r.executed.grid_dose_j_per_m2.max()
    assert not r.executed.verdict.passed
    assert tab.wait_for(lambda: len(_notifications(tab)) > n0)
    message = _notifications(tab)[-1]
    assert "joint 3 over current" in message
    assert "Traceback" not in message
    tab.click_button(ui.panel.gui_touch_up)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)


def test_simulated_sensor_bar_measures_the_run(ui: UvApp, tab: WsTab) -> None:
    """Connected to the simulated bar on the planned region, every sensor records dose and the chart shows D_req."""
    tab.click_button(ui.panel.gui_rate, "90 %")
    corners = np.array([[0.65, -0.12, 0.72], [0.85, -0.12, 0.72], [0.85, 0.12, 0.72], [0.65, 0.12, 0.72]])
    ui.session.set_corners(corners)
    tab.click_button(ui.panel.gui_plan)
    assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0), _notifications(tab)
    tab.click_button(ui.sensors.gui_connect)
    assert tab.wait_for(lambda: ui.sensors.reader is not None, timeout_s=10.0), _notifications(tab)
    try:
        bar = ui.sensors.positions_m
        assert bar is not None
        np.testing.assert_array_equal(bar, sensor_bar_on_region(ui.session.plan.region))
        # The region's longest side is along y: the bar runs along y through its centre, over its 0.24 m.
        np.testing.assert_allclose(bar[:, 0], 0.75, atol=1e-3)
        np.testing.assert_allclose(np.sort(bar[:, 1])[[0, -1]], [-0.112, 0.112], atol=1e-3)
        ui.session.time_scale = ui.session.plan.planned_duration_s / 3.0
        tab.click_button(ui.panel.gui_execute)
        assert tab.wait_for(lambda: ui.session.phase == Phase.DONE, timeout_s=60.0)
        assert tab.wait_for(
            lambda: ui.sensors.comparison is not None and ui.sensors.comparison.measured_j_per_m2.max() > 0
        )
        ui.sensors.refresh()
        cmp = ui.sensors.comparison
        assert cmp is not None
        inside = np.abs(bar[:, 1]) < 0.08  # sensors well inside the region's y span
        assert np.all(cmp.predicted_j_per_m2[inside] >= ui.session.settings.required_dose_j_per_m2 * 0.9)
        assert np.all(cmp.measured_j_per_m2 > 0)
        assert "D_req" in str(ui.sensors.gui_plot.figure.to_dict())
    finally:
        tab.click_button(ui.sensors.gui_disconnect)
        assert tab.wait_for(lambda: ui.sensors.reader is None)


def test_snap_to_surface_proposes_corners_on_the_table(ui: UvApp, tab: WsTab) -> None:
    """One click on the table and "Snap to surface" give 4 corners on the table top (0.72 m), inside its edges."""
    _click_down_at(tab, 0.6, 0.0)
    assert tab.wait_for(lambda: len(ui.session.corners) == 1)
    tab.click_button(ui.panel.gui_snap)
    assert tab.wait_for(lambda: len(ui.session.corners) == 4, timeout_s=20.0), _notifications(tab)
    c = np.asarray(ui.session.corners)
    x0 = TABLE.table_near_edge_x_m
    assert np.allclose(c[:, 2], TABLE.table_height_m, atol=0.01)
    assert np.all((c[:, 0] > x0 - 0.005) & (c[:, 0] < x0 + TABLE.table_size_m[0] + 0.005))
    assert np.all(np.abs(c[:, 1]) < TABLE.table_size_m[1] / 2 + 0.005)


def test_pathogen_choice_shows_its_constant_and_dose(ui: UvApp, tab: WsTab) -> None:
    """Choosing a library pathogen sets k to its value, shows its medium and reference, and D_req = −ln(S)/k."""
    name = next(n for n, p in ui.panel.library.items() if p.medium == "surface" and n != ui.session.settings.pathogen)
    entry = ui.panel.library[name]
    tab.set_value(ui.panel.gui_pathogen, name)
    assert tab.wait_for(lambda: ui.session.settings.pathogen == name)
    assert ui.session.settings.k_m2_per_j == entry.k_m2_per_j
    s = 1.0 - ui.session.settings.reduction_percent / 100.0
    assert ui.session.settings.required_dose_j_per_m2 == pytest.approx(-math.log(s) / entry.k_m2_per_j, rel=1e-12)
    # The panel is drawn by the callback's thread just after the session takes the choice: wait for it.
    assert tab.wait_for(lambda: f"{entry.k_m2_per_j:.4g} m²/J" in ui.panel.gui_pathogen_info.content)
    assert entry.medium in ui.panel.gui_pathogen_info.content


def test_voxel_toggle_swaps_points_for_voxels(ui: UvApp, tab: WsTab) -> None:
    """The voxel-view checkbox shows the world model's voxels and hides the points, and back."""
    assert ui.view.voxels is not None
    tab.set_value(ui.panel.gui_voxels, True)
    assert tab.wait_for(lambda: ui.view.voxels is not None and ui.view.voxels.visible and not ui.view.cloud.visible)
    tab.set_value(ui.panel.gui_voxels, False)
    assert tab.wait_for(lambda: ui.view.cloud.visible)


def test_base_handle_fixes_the_plans_base_pose(ui: UvApp, tab: WsTab) -> None:
    """Dragging the base handle makes the request carry that planar pose (x, y, yaw); "Clear corners" keeps it."""
    yaw = 0.3
    tab.send(
        _messages.TransformControlsUpdateMessage(
            name="/base_handle", wxyz=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), position=(0.1, -0.05, 0.0)
        )
    )
    assert tab.wait_for(lambda: ui.session.base_pose is not None)
    _place_region(ui, tab)
    x, y, got_yaw = ui.session.request().base_pose_xy_yaw or (np.nan, np.nan, np.nan)
    assert (x, y, got_yaw) == pytest.approx((0.1, -0.05, yaw), abs=1e-6)
    ui.session.set_base_pose(None)
