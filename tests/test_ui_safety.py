"""The web app's interlocks and sign-off over the websocket: countdown, person in the area, resume, history."""

# The session's execution, result and decision are Optional until the flow reaches them; the waits assert it.
# pyright: reportOptionalMemberAccess=false, reportOptionalSubscript=false

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.ui.server import UvApp, start
from app.ui.session import Phase
from tests.app_runner import running_app
from tests.viser_ws import WsTab

REGION_M = np.array([[0.55, -0.10, 0.72], [0.85, -0.10, 0.72], [0.85, 0.10, 0.72], [0.55, 0.10, 0.72]])
"""The 30 × 20 cm patch of the demo table of the UI tests."""


@pytest.fixture(scope="module")
def ui(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvApp]:
    """One app on the demo scene, its history in a temporary SQLite file."""
    db = tmp_path_factory.mktemp("db") / "history.sqlite3"
    with running_app("demo", report_root=tmp_path_factory.mktemp("reports"), db=f"sqlite:///{db}") as (_, app):
        yield app


def _banner(ui: UvApp) -> str:
    return ui.safety.gui_banner.content


def test_person_in_area_holds_the_run_then_resume_passes(ui: UvApp) -> None:  # noqa: PLR0915 -- one flow
    """Countdown, lamp on, a person walks in: lamp off (< 100 ms), held; clear + Resume → PASS, interruption kept."""
    tab = WsTab(ui.server.get_port())
    try:
        assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
        tab.set_value(ui.safety.gui_surface, "ward 3, bed table 2")
        tab.set_value(ui.safety.gui_arming, 1.0)
        assert tab.wait_for(lambda: ui.session.interlock_params.arming_delay_s == 1.0)
        ui.session.set_corners(REGION_M)
        tab.click_button(ui.panel.gui_plan)
        assert tab.wait_for(lambda: ui.session.phase == Phase.PLANNED, timeout_s=60.0)
        plan = ui.session.plan
        ui.session.time_scale = 5.0
        tab.click_button(ui.panel.gui_execute)
        assert tab.wait_for(lambda: "ARMING" in _banner(ui), timeout_s=5.0), _banner(ui)
        execution = ui.session.execution
        assert tab.wait_for(lambda: execution.interlocks.status.lamp_on, timeout_s=30.0)
        assert tab.wait_for(lambda: "LAMP ON" in _banner(ui), timeout_s=2.0), _banner(ui)
        time.sleep(0.5)
        tab.set_value(ui.safety.gui_person, True)
        assert tab.wait_for(lambda: execution.interlocks.status.state == "held", timeout_s=2.0)
        assert not execution.interlocks.status.lamp_on
        # The latency is recorded when the held segment has returned, a moment after the state turns "held".
        assert tab.wait_for(lambda: len(execution.interlocks.lamp_off_latencies_s) > 0, timeout_s=5.0)
        assert execution.interlocks.lamp_off_latencies_s[0] < 0.1
        assert tab.wait_for(lambda: "HELD" in _banner(ui), timeout_s=2.0)
        assert ui.safety.gui_resume.disabled  # not while the person is there
        tab.set_value(ui.safety.gui_person, False)
        assert tab.wait_for(lambda: not ui.safety.gui_resume.disabled, timeout_s=2.0)
        tab.click_button(ui.safety.gui_resume)
        assert tab.wait_for(lambda: ui.session.phase == Phase.DONE, timeout_s=120.0)
        result = ui.session.result
        assert not result.stopped_early
        # The region grid (dose on the plane, no shadows) is fully dosed after the resume. The real-surface
        # verdict also judges points the lamp cannot light (at the foot of the mug and the box): the same with
        # or without the interruption, so it is not asserted here (tests/test_interlocks.py checks PASS).
        grid = result.executed.grid_verdict
        assert grid.passed, grid.min_dose_j_per_m2
        kinds = [e.kind for e in execution.interlocks.events]
        assert kinds.count("interruption") == 1
        assert kinds.count("resume") == 1
        assert kinds.count("arming") == 2  # the countdown ran again before the lamp came back on
        assert ui.session.run_report["job"]["interruptions"] == 1
        assert ui.session.job_id is not None
        # Approve: the operator's name is asked once for this tab.
        tab.click_button(ui.panel.gui_approve)
        assert tab.wait_for(lambda: ui.safety.dialog is not None and ui.safety.dialog["kind"] == "operator")
        tab.set_value(ui.safety.dialog["text"], "A. Supervisor")
        tab.click_button(ui.safety.dialog["ok"])
        passed = ui.session.run_report["verdict"] == "pass"
        if not passed:  # a shadowed point of the real surface: approving needs a reason
            assert tab.wait_for(lambda: ui.safety.dialog["kind"] == "reason")
            tab.set_value(ui.safety.dialog["text"], "shadow at the foot of the mug, wiped by hand")
            tab.click_button(ui.safety.dialog["ok"])
        assert tab.wait_for(lambda: ui.session.phase == Phase.APPROVED, timeout_s=20.0)
    finally:
        tab.close()
    out: Path = ui.session.decision.report_dir
    report = json.loads((out / "report.json").read_text())
    assert report["sign_off"]["operator"] == "A. Supervisor"
    assert report["sign_off"]["decision"] == ("approved" if passed else "approved despite FAIL")
    assert report["job"]["surface"] == "ward 3, bed table 2"
    assert (out / "certificate.pdf").stat().st_size > 10_000
    job = ui.session.station.job(ui.session.job_id)
    assert job["decision"] == report["sign_off"]["decision"]
    assert job["operator"] == "A. Supervisor"
    assert job["report_dir"] == str(out.resolve())
    assert [e["kind"] for e in job["events"]].count("interruption") == 1
    assert set(job["files_sha256"]) >= {"report.json", "certificate.pdf", "dose_executed.npz"}
    assert job["lamp_on_s"] > 0.5 * float(np.sum(np.diff(plan.robot.trajectory.times_s)
                                                 * plan.robot.trajectory.lamp_on[:-1]))  # fmt: skip
    # The History panel lists the job; opening it shows its certificate's picture.
    assert f"#{ui.session.job_id}" in "".join(ui.history.gui_job.options)
    ui.history.open(ui.session.job_id)
    assert ui.history.gui_image.visible
    assert not ui.history.gui_download.disabled
    assert "Lamp **seed-flashlight**" in ui.safety.gui_lamp_hours.content


def test_stop_during_the_countdown_cancels(ui: UvApp) -> None:
    """Stop while the arming countdown runs: the lamp never comes on, the run ends stopped early."""
    if ui.session.phase not in (Phase.IDLE, Phase.PLANNED):
        ui.session.set_corners(np.zeros((0, 3)))
    ui.session.set_arming_delay(30.0)
    ui.session.set_corners(REGION_M)
    ui.session.make_plan()
    ui.session.execute()
    execution = ui.session.execution
    deadline = time.monotonic() + 5.0
    while execution.interlocks.status.state != "arming" and time.monotonic() < deadline:
        time.sleep(0.02)
    ui.session.stop()
    assert ui.session.wait_idle(5.0)
    assert ui.session.result is not None
    assert ui.session.result.stopped_early
    assert execution.interlocks.lamp_on_s == 0.0
    assert [e.kind for e in execution.interlocks.events][-1] == "cancelled"
    assert ui.session.result.executed.verdict.max_dose_j_per_m2 == 0.0


def test_history_survives_an_app_restart(ui: UvApp) -> None:
    """A second app on the same history database (a restarted station) lists the first app's jobs."""
    history = ui.session.station.history
    assert history is not None
    before = history.jobs()
    assert before, "the module's earlier tests recorded jobs"
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        server, again = start("demo", host="127.0.0.1", port=0, db=history.url)
    try:
        assert again.session.station.history is not None
        assert [r["id"] for r in again.session.station.jobs()] == [r["id"] for r in before]
        assert "ward 3, bed table 2" in again.history.gui_table.content
        assert again.session.station.lamp_hours("seed-flashlight") == pytest.approx(
            history.lamp_hours("seed-flashlight"), rel=1e-12
        )
    finally:
        again.close()
        server.stop()


def test_history_panel_sends_the_certificate(ui: UvApp) -> None:
    """Open a recorded job in the History panel and download: the tab receives the job's certificate.pdf bytes."""
    jobs = [r for r in ui.session.station.jobs() if r["report_dir"]]
    assert jobs, "the module's first test signed a job"
    job_id = int(jobs[0]["id"])
    pdf = ui.session.station.job_file(job_id, "certificate.pdf")
    assert pdf is not None
    assert pdf.startswith(b"%PDF")
    tab = WsTab(ui.server.get_port())
    try:
        assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
        ui.history.refresh()
        label = next(k for k, v in ui.history._ids.items() if v == job_id)
        tab.set_value(ui.history.gui_job, label)
        assert tab.wait_for(lambda: ui.history.gui_job.value == label)
        tab.click_button(ui.history.gui_open)
        assert tab.wait_for(lambda: ui.history.opened == job_id)
        tab.click_button(ui.history.gui_download)
        assert tab.wait_for(lambda: bool(tab.of_type("FileTransferStartDownload")))
        (start_msg,) = tab.of_type("FileTransferStartDownload")
        assert start_msg["filename"] == f"uvbot_job{job_id}_certificate.pdf"
        assert start_msg["size_bytes"] == len(pdf)
        assert tab.wait_for(lambda: sum(len(m["content"]) for m in tab.of_type("FileTransferPart")) == len(pdf))
        assert b"".join(m["content"] for m in tab.of_type("FileTransferPart")) == pdf
    finally:
        tab.close()
