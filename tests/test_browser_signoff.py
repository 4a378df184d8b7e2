"""In headless Chromium: approving a FAILED run without a written reason is refused; with one it is signed."""

# The session's execution, report and decision are Optional until the flow reaches them; the waits assert it.
# pyright: reportOptionalMemberAccess=false, reportOptionalSubscript=false, reportArgumentType=false

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from tests.browser_flow import CHROMIUM

pytestmark = pytest.mark.browser

if not CHROMIUM.exists():
    if os.environ.get("CI"):
        raise RuntimeError(f"CI is set but {CHROMIUM} is absent: the browser test must run in CI")
    pytest.skip(f"{CHROMIUM} is absent (the browser test needs the system Chromium)", allow_module_level=True)

REGION_M = np.array([[0.55, -0.10, 0.72], [0.85, -0.10, 0.72], [0.85, 0.10, 0.72], [0.55, 0.10, 0.72]])


def _wait(page, predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        page.wait_for_timeout(50)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_fail_needs_a_reason_to_be_approved(tmp_path: Path) -> None:
    """A run stopped early FAILs; Approve asks the operator once, then a reason; an empty reason is refused."""
    from app.ui.session import Phase
    from tests.app_runner import running_app
    from tests.browser_flow import chromium_page

    opts = {"report_root": tmp_path / "reports", "db": f"sqlite:///{tmp_path / 'history.sqlite3'}"}
    with running_app("demo", **opts) as (server, app), chromium_page() as (_, page):
        page.goto(f"http://127.0.0.1:{server.get_port()}/")
        page.get_by_role("button", name="Plan path").wait_for(timeout=60_000)
        app.session.set_corners(REGION_M)
        page.get_by_role("button", name="Plan path").click()
        _wait(page, lambda: app.session.phase == Phase.PLANNED, 90.0, "the plan")
        app.session.time_scale = 2.0
        page.get_by_role("button", name="Execute path").click()
        page.get_by_text("ARMING").first.wait_for(timeout=10_000)  # the banner's countdown
        _wait(page, lambda: app.session.execution.interlocks.status.lamp_on, 30.0, "the lamp to come on")
        page.get_by_text("UV-C LAMP ON").first.wait_for(timeout=5_000)
        page.get_by_role("button", name="Stop").click()
        _wait(page, lambda: app.session.phase == Phase.DONE, 30.0, "the stopped run")
        assert app.session.run_report["verdict"] == "fail"

        page.get_by_role("button", name="Approve").click()
        dialog = page.get_by_role("dialog")
        dialog.get_by_text("Operator name").wait_for(timeout=10_000)
        dialog.locator("input").first.fill("A. Supervisor")
        dialog.get_by_role("button", name="Sign in").click()
        page.get_by_text("Approve a FAILED run?").wait_for(timeout=10_000)
        page.get_by_role("button", name="Approve despite FAIL").click()
        page.get_by_text("needs a written reason").first.wait_for(timeout=10_000)
        assert app.session.phase == Phase.DONE  # refused: nothing signed
        reports = tmp_path / "reports"
        assert not reports.exists() or not any(reports.iterdir())  # no report folder written

        reason = "edge strip re-wiped by hand; checked with a UV indicator card"
        page.get_by_role("dialog").locator("textarea").first.fill(reason)
        page.get_by_role("button", name="Approve despite FAIL").click()
        _wait(page, lambda: app.session.phase == Phase.APPROVED, 30.0, "the signed approval")
        page.get_by_text("approved despite FAIL").first.wait_for(timeout=10_000)
    out = app.session.decision.report_dir
    report = json.loads((out / "report.json").read_text())
    assert report["verdict"] == "fail"
    assert report["sign_off"] == {**report["sign_off"], "operator": "A. Supervisor",
                                  "decision": "approved despite FAIL", "reason": reason}  # fmt: skip
    job = app.session.station.job(app.session.job_id)
    assert job["decision"] == "approved despite FAIL"
    assert job["decision_reason"] == reason
    assert (out / "certificate.pdf").stat().st_size > 10_000
