"""Web-app benchmark: heat-map frame cost (image texture vs vertex-coloured GLB) and the browser flow's latencies.

Prints one JSON object. The browser part runs the real flow in headless Chromium (skipped when
/usr/bin/chromium is absent): "Plan path" click → path on the page, and the heat-map update rate
and frame size that the browser's websocket receives while the robot moves.

Click → path is timed in the page (tests/browser_flow.py): from the click event on the button to the
end of the first WebGL frame that drew the path's line geometry. The first click of the session and
PLAN_REPEATS more are timed; "server" is the click until the server handed the drawing to its
websocket, "page" the rest (websocket out, decoding, scene update, the frames).
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from viser._scene_api import _encode_image_binary

from app.ui.heatmap import HeatmapStyle, colormap_rgb, dose_to_rgba

D_REQ = 79.7
TARGET_PLAN_S = 1.0
TARGET_RATE_HZ = 5.0
PLAN_REPEATS = 4


def _dose_field(rows: int, cols: int) -> np.ndarray:
    """A realistic partial dose map: lanes done on the left half, a smooth edge (no physics; test pattern)."""
    u = np.linspace(0, 1, cols)[None, :]
    v = np.linspace(0, 1, rows)[:, None]
    return 2 * D_REQ * np.clip(1.5 - 2 * u, 0, 1) * (0.8 + 0.2 * np.cos(12 * np.pi * v))


def _texture_frame(rows: int, cols: int, reps: int = 20) -> dict[str, float]:
    d = _dose_field(rows, cols)
    style = HeatmapStyle(required_dose_j_per_m2=D_REQ)
    inside = np.ones_like(d, bool)
    t0 = time.perf_counter()
    for _ in range(reps):
        rgba = dose_to_rgba(d, inside, style, rows_cols=(rows, cols))
        _, data = _encode_image_binary(rgba[::-1], "png", jpeg_quality=None)
    ms = 1000 * (time.perf_counter() - t0) / reps
    return {"bytes_per_frame": len(data), "ms_per_frame": ms}


def _glb_frame(rows: int, cols: int, reps: int = 5) -> dict[str, float]:
    d = _dose_field(rows, cols)
    uu, vv = np.meshgrid(np.arange(cols) * 0.005, np.arange(rows) * 0.005)
    verts = np.column_stack([uu.ravel(), vv.ravel(), np.zeros(uu.size)])
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, e])])
    t0 = time.perf_counter()
    for _ in range(reps):
        rgba = np.empty((rows * cols, 4), np.uint8)
        rgba[:, :3] = colormap_rgb(d.ravel() / (2 * D_REQ))
        rgba[:, 3] = 200
        mesh = trimesh.Trimesh(verts, faces, vertex_colors=rgba, process=False)
        buf = io.BytesIO()
        buf.write(mesh.export(file_type="glb"))
    ms = 1000 * (time.perf_counter() - t0) / reps
    return {"bytes_per_frame": len(buf.getvalue()), "ms_per_frame": ms}


def _browser() -> dict[str, object]:
    from tests.browser_flow import CHROMIUM, chromium_page, run_flow

    if not CHROMIUM.exists():
        return {"skipped": f"{CHROMIUM} absent"}
    from app.ui.server import start

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        with tempfile.TemporaryDirectory() as tmp:
            with contextlib.redirect_stdout(sys.stderr):  # viser's banner; stdout carries the JSON only
                server, app = start("demo", host="127.0.0.1", port=0, report_root=Path(tmp))
            try:
                with chromium_page() as (_, page):
                    m = run_flow(app, page, Path(tmp) / "artifacts", run_wall_s=5.0, plan_repeats=PLAN_REPEATS)
            finally:
                app.close()
                with contextlib.redirect_stdout(sys.stderr):
                    server.stop()
    lat = m.plan_latencies

    def median(values: list[float]) -> float:
        return round(float(np.median(values)), 3)

    return {
        "plan_click_to_preview_s": round(m.plan_click_to_preview_s, 3),
        "plan_click_to_preview_median_s": median([x.click_to_preview_s for x in lat]),
        "plan_click_to_preview_all_s": [round(x.click_to_preview_s, 3) for x in lat],
        "plan_preview_server_median_s": median([x.server_preview_s for x in lat]),
        "plan_preview_page_median_s": median([x.page_preview_s for x in lat]),
        "plan_click_to_path_s": round(m.plan_click_to_path_s, 3),
        "plan_click_to_path_median_s": median([x.click_to_plan_s for x in lat]),
        "plan_path_server_median_s": median([x.server_plan_s for x in lat]),
        "planning_time_s": round(app.session.plan.planning_time_s, 3),
        "execution_wall_s": round(m.execution_wall_s, 2),
        "heatmap_frames": m.heatmap_frames,
        "heatmap_rate_hz_in_browser": round(m.heatmap_rate_hz, 2),
        "heatmap_rate_hz_in_browser_mean_over_run": round(m.heatmap_mean_rate_hz, 2),
        "heatmap_rate_hz_pushed_by_server": round(m.server_rate_hz, 2),
        "page_fps_software_webgl": round(m.page_fps, 2),
        "heatmap_bytes_per_frame_on_wire": round(m.heatmap_bytes_per_frame),
        "server_heatmap_ms_per_frame": round(app.heatmap.last_frame_ms, 2),
        "coverage_text": m.coverage_text,
    }


def main() -> None:
    """Run and print the JSON."""
    encode = {
        f"{name}_{r}x{c}": fn(r, c)
        for r, c in ((40, 60), (120, 240), (200, 200))
        for name, fn in (("texture_png", _texture_frame), ("glb", _glb_frame))
    }
    browser = _browser()
    out: dict[str, object] = {
        "name": "ui",
        "heatmap_encoding": encode,
        "browser": browser,
        "targets": {
            "plan_click_to_preview_s": f"< {TARGET_PLAN_S}",
            "plan_click_to_path_s": f"< {TARGET_PLAN_S}",
            "heatmap_rate_hz": f">= {TARGET_RATE_HZ}",
        },
    }
    if "plan_click_to_path_s" in browser:
        out["pass"] = {
            "plan_click_to_preview": max(browser["plan_click_to_preview_all_s"]) < TARGET_PLAN_S,  # type: ignore[arg-type]
            "plan_click_to_full_plan": browser["plan_click_to_path_s"] < TARGET_PLAN_S,  # type: ignore[operator]
            "heatmap_rate": browser["heatmap_rate_hz_in_browser"] >= TARGET_RATE_HZ,  # type: ignore[operator]
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
