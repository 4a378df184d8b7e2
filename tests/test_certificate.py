"""The dose certificate rendered by poppler (pdftoppm, pdftotext): the map, the verdict, D_req, the operator."""

from __future__ import annotations

import io
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.history import JobHistory
from app.history.station import Station
from app.io.certificate import render_certificate
from app.io.manifest import data_sha256, read_manifest
from app.job import JobRequest, execute_job, plan_job
from app.job.interlocks import InterlockGuard, InterlockParams, SimulatedIntrusion

STRIP = np.array([[0.5, -0.1, 0.72], [0.7, -0.1, 0.72], [0.7, 0.1, 0.72], [0.5, 0.1, 0.72]])
needs_poppler = pytest.mark.skipif(
    shutil.which("pdftoppm") is None or shutil.which("pdftotext") is None,
    reason="poppler-utils (pdftoppm, pdftotext) not installed: apt-get install poppler-utils",
)


@pytest.fixture(scope="module")
def run():
    """A small job executed on the simulator with one interruption: plan, execution, result."""
    plan = plan_job(None, JobRequest(corners_world_m=STRIP, reduction_percent=99.9, pathogen="ebola",
                                     base_pose_xy_yaw=(0.0, 0.0, 0.0), cell_m=0.01))  # fmt: skip
    assert plan.robot is not None
    traj = plan.robot.trajectory
    at_s = float(traj.times_s[np.flatnonzero(traj.lamp_on)[40]])
    guard = InterlockGuard(InterlockParams(arming_delay_s=0.0, auto_resume=True),
                           sources=(SimulatedIntrusion(at_s, 0.0),))  # fmt: skip
    execution = execute_job(plan, time_scale=math.inf, interlocks=guard)
    return plan, execution, execution.wait()


def _text(pdf: Path) -> str:
    return subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout


def _png(pdf: Path, tmp_path: Path) -> np.ndarray:
    subprocess.run(["pdftoppm", "-r", "50", "-png", "-singlefile", str(pdf), str(tmp_path / "page")], check=True)
    with Image.open(tmp_path / "page.png") as page:
        return np.asarray(page.convert("RGB"))


@needs_poppler
def test_signed_certificate_renders_with_verdict_dreq_operator(run, tmp_path: Path) -> None:
    """Poppler draws one A4 page that is not blank and has the dose map's colours; pdftotext finds the facts."""
    plan, execution, result = run
    station = Station(JobHistory(f"sqlite:///{tmp_path / 'h.sqlite3'}"), tmp_path / "reports")
    report = station.run_report(plan, result, execution, surface="ward 3, bed table 2")
    job_id = station.record_run(report)
    decision, out = station.sign(plan, result, report, job_id, "approved", operator="A. Supervisor", reason=None)
    pdf = out / "certificate.pdf"
    text = _text(pdf)
    assert "APPROVED by A. Supervisor" in text
    assert "Verdict: PASS" in text
    assert f"D_req = {plan.required_dose_j_per_m2:.1f} J/m²" in text
    assert "Operator: A. Supervisor" in text
    assert "ward 3, bed table 2" in text
    assert "Interruptions: 1" in text
    assert "interruption: person in the area" in text
    for name, h in data_sha256(out).items():  # the data files' hashes are printed on the page
        assert h in text
        assert name in text
    img = _png(pdf, tmp_path)
    h_px, w_px, _ = img.shape
    assert h_px / w_px == pytest.approx(297 / 210, rel=0.01)  # A4 portrait
    assert img.std() > 20.0, "the rendered certificate is blank"
    r, g, b = (img[..., k].astype(int) for k in range(3))
    assert np.count_nonzero((g > r + 30) & (g > b - 10)) > 500, "no viridis greens: the dose map is missing"
    # The report's picture is the same page.
    with Image.open(out / "heatmap.png") as picture:
        assert picture.size[1] / picture.size[0] == pytest.approx(297 / 210, rel=0.01)
    assert read_manifest(out) is not None
    assert decision.decision == "approved"


@needs_poppler
def test_failed_run_approved_with_reason_and_unsigned_certificate(run, tmp_path: Path) -> None:
    """A FAIL approved with a reason says so on the page; a certificate without sign-off says NOT APPROVED."""
    plan, execution, result = run
    station = Station(None, tmp_path / "reports")
    report = station.run_report(plan, result, execution, surface="sink")
    failed = {**report, "verdict": "fail"}
    reason = "corner re-wiped by hand, checked with the UV card"
    decision, out = station.sign(plan, result, failed, None, "approved", operator="B. Nurse", reason=reason)
    assert decision.decision == "approved despite FAIL"
    text = _text(out / "certificate.pdf")
    assert "APPROVED DESPITE FAIL by B. Nurse" in text
    assert reason in " ".join(text.split())
    saved = json.loads((out / "report.json").read_text())
    assert saved["sign_off"]["reason"] == reason
    unsigned = tmp_path / "unsigned.pdf"
    with np.load(out / "dose_executed.npz") as npz:
        unsigned.write_bytes(render_certificate({k: v for k, v in saved.items() if k != "sign_off"}, npz, {},
                                                fmt="pdf"))  # fmt: skip
    text = _text(unsigned)
    assert "NOT APPROVED" in text
    assert "Decision: not approved" in text


def test_certificate_draws_an_optional_unreachable_mask(run) -> None:
    """Dose maps that carry an unreachable-by-light mask get it drawn (and maps without one still draw)."""
    plan, _, result = run
    maps = result.executed
    rows, cols = maps.grid.grid_shape
    npz = {
        "T_world_grid": maps.grid.T_world_grid, "grid_shape": np.array([rows, cols]), "grid_cell_m": np.array(0.01),
        "grid_dose_j_per_m2": maps.grid_dose_j_per_m2, "grid_inside": maps.grid.region_mask,
        "grid_unreachable": np.arange(rows * cols) % 7 == 0,
    }  # fmt: skip
    report = {"required_dose_j_per_m2": plan.required_dose_j_per_m2, "k_m2_per_j": 0.0867, "reduction_percent": 99.9,
              "region_corners_world_m": STRIP.tolist(), "verdict": "pass"}  # fmt: skip
    png = render_certificate(report, npz, {}, fmt="png")
    with Image.open(io.BytesIO(png)) as img:
        assert img.size[0] > 800
