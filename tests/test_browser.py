"""End to end in headless Chromium: click corners on the canvas, 99.9 %, plan, execute, approve, report on disk."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.app_runner import running_app
from tests.browser_flow import CHROMIUM, artifacts_dir

pytestmark = pytest.mark.browser

if not CHROMIUM.exists():
    if os.environ.get("CI"):
        raise RuntimeError(f"CI is set but {CHROMIUM} is absent: the browser test must run in CI")
    pytest.skip(f"{CHROMIUM} is absent (the browser test needs the system Chromium)", allow_module_level=True)


def _viridis_like_pixels(img: np.ndarray) -> int:
    """Pixels of the heat map's green-to-yellow half (no object of the demo scene has these hues)."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(np.sum((g > 120) & (g > r + 15) & (g > b + 40)))


def test_supervisor_flow_in_chromium(tmp_path: Path) -> None:
    """The whole flow works from the page; the report is written; the screenshot shows the scene and the heat map."""
    from tests.browser_flow import chromium_page, run_flow

    with running_app("demo", report_root=tmp_path / "reports") as (_, app), chromium_page() as (_, page):
        m = run_flow(app, page, artifacts_dir())
    v = app.session.result.executed.verdict
    match = re.search(r"Coverage (\d+\.\d) %", m.coverage_text)
    assert match is not None, m.coverage_text
    shown = float(match.group(1))
    assert shown == pytest.approx(100 * v.coverage_fraction, abs=0.05)
    assert shown >= 95.0  # planned at D_req × the safety margin: the executed run must cover the region
    report = json.loads((m.report_dir / "report.json").read_text())
    assert report["supervisor"]["decision"] == "approved"
    assert report["reduction_percent"] == 99.9
    assert report["required_dose_j_per_m2"] == pytest.approx(-np.log(1e-3) / 0.0867, rel=1e-6)
    for name in ("heatmap.png", "cells.csv", "dose_executed.npz"):
        assert (m.report_dir / name).stat().st_size > 0
    img = np.asarray(Image.open(m.screenshot).convert("RGB"))
    assert img.std() > 20.0, "the screenshot is blank"
    assert _viridis_like_pixels(img) > 500, "the heat map's colours do not appear in the screenshot"
    assert m.heatmap_frames >= 5, f"{m.heatmap_frames} heat-map frames of {m.frames_during_execution}"
    assert m.heatmap_rate_hz >= 5.0, "the heat map must reach the page at ≥ 5 Hz while the robot doses"
    print(
        f"\nplan click → path {m.plan_click_to_path_s:.2f} s; heat map {m.heatmap_rate_hz:.1f} Hz in the browser"
        f" while dosing ({m.heatmap_mean_rate_hz:.1f} Hz over the run, {m.server_rate_hz:.1f} Hz pushed,"
        f" page at {m.page_fps:.1f} fps),"
        f" {m.heatmap_bytes_per_frame / 1000:.1f} KB/frame over {m.execution_wall_s:.1f} s"
    )
