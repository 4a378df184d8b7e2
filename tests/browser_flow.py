"""The supervisor's flow in headless Chromium (Playwright), shared by tests/test_browser.py and bench/bench_ui.py.

Corners are placed by real mouse clicks on the WebGL canvas: the camera is put at a known pose, the
corner's world point is projected to a pixel with the camera the page reports, and the mouse clicks
there; viser's client casts the ray and the app picks the cloud point under it.

"Plan path" click → path latency is measured inside the page (``PAGE_PROBE_JS``): from the click event
the browser dispatched on the button to the end of the first WebGL frame that drew the path node's line
geometry with the segment count the server sent (the frame read back, so its pixels are rasterised).
"""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import viser
import viser.transforms as vtf
from playwright.sync_api import BrowserContext, Page, ViewportSize, sync_playwright

from app.ui.server import PATH_NODE, PlanTiming, UvApp
from app.ui.session import Phase
from tests.viser_ws import decode_frame

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
HEATMAP_NODE = "/dose/heatmap"
VIEWPORT: ViewportSize = {"width": 1120, "height": 700}
TABLE_Z_M = 0.72
REGION_XY_M = ((0.55, -0.10), (0.85, -0.10), (0.85, 0.10), (0.55, 0.10))
"""A 30 × 20 cm patch of the demo table between the mug and the box."""
CAMERA_POSITION_M = (0.7, -0.9, 1.9)
"""Beside the table, above the mug's top: every corner is seen without the robot or the mug in the way."""
CAMERA_LOOK_AT_M = (0.7, -0.02, 0.72)
SHOT_CAMERA_POSITION_M = (1.3, -0.6, 1.35)
"""The screenshot's view: from the far side of the table, the region, the heat map and the robot behind it."""
SHOT_CAMERA_LOOK_AT_M = (0.65, 0.0, 0.72)


PAGE_PROBE_JS = """
(pathNode) => {
  if (window.__uvbotLatency) return;
  const m = window.__viserMutable;  // viser's own hook for end-to-end tests
  if (!m || !m.scene || !m.canvas) throw new Error("viser's test hook window.__viserMutable is missing");
  const L = (window.__uvbotLatency = { clicks: [], draws: [] });
  const now = () => performance.timeOrigin + performance.now();
  document.addEventListener("click", (e) => {
    const b = e.target instanceof Element ? e.target.closest("button") : null;
    if (b && b.textContent.trim() === "Plan path") L.clicks.push(performance.timeOrigin + e.timeStamp);
  }, true);
  const gl = m.canvas.getContext("webgl2") || m.canvas.getContext("webgl");
  const pixel = new Uint8Array(4);
  const hooked = new WeakSet();
  const seen = new Set();
  let pending = [];
  const scene = m.scene;
  const before = scene.onBeforeRender;
  const after = scene.onAfterRender;
  scene.onBeforeRender = function (...args) {
    before.apply(this, args);
    const node = m.nodeRefFromName[pathNode];
    if (!node) return;
    node.traverse((o) => {
      if (hooked.has(o) || !o.isMesh) return;  // LineSegments2 is a mesh of instanced segments
      hooked.add(o);
      const drawn = o.onAfterRender;
      o.onAfterRender = function (renderer, sc, camera, geometry, ...rest) {
        drawn.call(this, renderer, sc, camera, geometry, ...rest);
        if (seen.has(geometry.uuid)) return;
        seen.add(geometry.uuid);
        const start = geometry.attributes.instanceStart;
        pending.push(start ? start.count : -1);
      };
    });
  };
  scene.onAfterRender = function (...args) {
    after.apply(this, args);
    if (!pending.length) return;
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);  // returns once this frame is rasterised
    const t = now();
    for (const segments of pending) L.draws.push({ t, segments });
    pending = [];
  };
}
"""
"""Installed once per page: records the "Plan path" click events and, for every new line geometry of the
path node, when the first frame that drew it was finished (epoch ms)."""


@dataclasses.dataclass(kw_only=True)
class PlanLatency:
    """One "Plan path" click, timed from the page's click event [s]."""

    click_to_preview_s: float
    """To the end of the first frame with the lanes' preview drawn."""
    click_to_plan_s: float
    """To the end of the first frame with the full plan's path drawn."""
    server_preview_s: float
    """To the server handing the preview to its websocket (the click's trip in, ``preview_path``, drawing)."""
    server_plan_s: float
    """To the server handing the full plan to its websocket."""

    @property
    def page_preview_s(self) -> float:
        """The page's share of the preview: the websocket out, decoding, the scene update, the frames [s]."""
        return self.click_to_preview_s - self.server_preview_s


@dataclasses.dataclass(kw_only=True)
class FlowMetrics:
    """What the flow measured in the browser."""

    plan_click_to_preview_s: float
    """From the "Plan path" click to the lanes' preview drawn in the page's WebGL frame (first click) [s]."""
    plan_click_to_path_s: float
    """From the "Plan path" click to the full plan's path drawn in the page (first click) [s]."""
    plan_latencies: list[PlanLatency]
    """The first click, then the repeated ones (``plan_repeats``)."""
    execution_wall_s: float
    frames_during_execution: int
    """All websocket frames the page received while the robot moved."""
    heatmap_frames: int
    """Websocket frames that carried a heat-map texture during execution."""
    heatmap_rate_hz: float
    """Heat-map frames per second reaching the page while the dose changes: 1 / median gap between them [Hz].

    viser sends nothing when the texture is unchanged (lamp off: transfers and base drives), so the mean
    over the whole run (``heatmap_mean_rate_hz``) counts those pauses as well."""
    heatmap_mean_rate_hz: float
    """Heat-map frames per second over the whole run [Hz]."""
    server_rate_hz: float
    """Live pushes per second the server made in the same time [Hz]."""
    page_fps: float
    """Animation frames per second the page managed meanwhile (software WebGL here) [Hz]."""
    heatmap_bytes_per_frame: float
    """Mean websocket frame size of those frames [bytes]."""
    coverage_text: str
    report_dir: Path
    screenshot: Path


@contextmanager
def chromium_page() -> Iterator[tuple[BrowserContext, Page]]:
    """A headless Chromium page from the system's browser (never a downloaded one)."""
    with tempfile.TemporaryDirectory(prefix="uvbot-chromium-") as profile, sync_playwright() as pw:
        # Playwright takes the profile as user_data_dir (it refuses --user-data-dir in args): same flag.
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS, viewport=VIEWPORT
        )
        try:
            yield ctx, ctx.pages[0] if ctx.pages else ctx.new_page()
        finally:
            ctx.close()


def _pixel_of(camera: viser.CameraHandle, p_world_m: tuple[float, float, float]) -> tuple[float, float]:
    """Project a world point with the page's camera (OpenCV frame: z forward, y down; fov is vertical)."""
    R = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(p_world_m) - np.asarray(camera.position))
    f = (camera.image_height / 2) / np.tan(camera.fov / 2)
    return float(f * pc[0] / pc[2] + camera.image_width / 2), float(f * pc[1] / pc[2] + camera.image_height / 2)


def _move_camera(client: viser.ClientHandle, position: tuple, look_at: tuple) -> None:
    """Move the page's camera and wait until the page itself reports the new pose (the server's copy is optimistic)."""
    reports: list[np.ndarray] = []
    client.camera.on_update(lambda cam: reports.append(np.asarray(cam.position)))
    client.camera.position, client.camera.look_at = position, look_at
    _wait(lambda: any(np.allclose(p, position, atol=1e-3) for p in reports), 20.0, "the page to report its camera")
    time.sleep(0.3)


def _wait(predicate, timeout_s: float, what: str, page: Page | None = None) -> None:
    """Poll; with a page, poll through Playwright so its events (websocket frames) are delivered on time."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        if page is not None:
            page.wait_for_timeout(20)
        else:
            time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def click_plan(app: UvApp, page: Page) -> PlanLatency:
    """Click "Plan path" as a person does and time it in the page until the full plan's path is drawn."""
    page.evaluate(PAGE_PROBE_JS, PATH_NODE)
    clicks0 = page.evaluate("window.__uvbotLatency.clicks.length")
    draws0 = page.evaluate("window.__uvbotLatency.draws.length")
    app.plan_timing = None
    page.get_by_role("button", name="Plan path").click()
    _wait(lambda: app.plan_timing is not None and app.plan_timing.plan_sent_at_s is not None, 60.0, "the plan", page)
    timing = app.plan_timing
    assert timing is not None
    assert timing.preview_sent_at_s is not None
    assert timing.plan_sent_at_s is not None

    page.wait_for_function(f"window.__uvbotLatency.draws.length >= {draws0 + 1}", polling=100, timeout=30_000)

    def drawn() -> tuple[dict, dict] | None:
        return _preview_and_plan(page.evaluate(f"window.__uvbotLatency.draws.slice({draws0})"), timing)

    _wait(lambda: drawn() is not None, 30.0, "the plan's path in a rendered frame", page)
    preview, plan = drawn()  # type: ignore[misc]
    clicks = page.evaluate(f"window.__uvbotLatency.clicks.slice({clicks0})")
    assert len(clicks) == 1, f"expected one click event on 'Plan path', the page saw {len(clicks)}"
    click_s = clicks[0] / 1000.0
    assert timing.received_at_s >= click_s - 0.01, "page and server clocks disagree"
    return PlanLatency(
        click_to_preview_s=preview["t"] / 1000.0 - click_s,
        click_to_plan_s=plan["t"] / 1000.0 - click_s,
        server_preview_s=timing.preview_sent_at_s - click_s,
        server_plan_s=timing.plan_sent_at_s - click_s,
    )


def _preview_and_plan(draws: list[dict], timing: PlanTiming) -> tuple[dict, dict] | None:
    """The first drawn path geometry with the plan's segment count, and before it the first with the preview's.

    A plan made ahead of the click reaches the page right after its preview: when they were drawn in one frame
    (no preview on screen alone), the plan's draw stands for the preview's too.
    """
    if timing.preview_segments == timing.plan_segments:  # told apart by their order alone
        firsts = [d for d in draws if d["segments"] == timing.plan_segments]
        return (firsts[0], firsts[1]) if len(firsts) >= 2 else None
    i = next((k for k, d in enumerate(draws) if d["segments"] == timing.plan_segments), None)
    if i is None:
        return None
    preview = next((d for d in draws[:i] if d["segments"] == timing.preview_segments), draws[i])
    return preview, draws[i]


def _click_corners(app: UvApp, page: Page, client: viser.ClientHandle, artifacts: Path) -> None:
    """Click the region's corners on the canvas, one after the other (a screenshot if a click adds none)."""
    for x, y in REGION_XY_M:
        n = len(app.session.corners)
        u, v = _pixel_of(client.camera, (x, y, TABLE_Z_M))
        page.mouse.click(u, v)
        try:
            _wait(lambda n=n: len(app.session.corners) == n + 1, 15.0, f"corner {n + 1} from a canvas click")
        except AssertionError:
            artifacts.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(artifacts / "ui_flow_failed_click.png"))
            raise AssertionError(
                f"click at pixel ({u:.0f}, {v:.0f}) for {(x, y)} added no corner; corners {app.session.corners},"
                f" camera {client.camera.position} {client.camera.wxyz} fov {client.camera.fov}"
            ) from None


def _approve(app: UvApp, page: Page) -> None:
    """Approve the finished run, signing in first; a FAIL is approved with a reason."""
    page.get_by_role("button", name="Approve").click()
    dialog = page.get_by_role("dialog")  # the tab's first decision asks the operator's name
    dialog.get_by_text("Operator name").wait_for(timeout=10_000)
    dialog.locator("input").first.fill("A. Supervisor")
    dialog.get_by_role("button", name="Sign in").click()
    _wait(lambda: app.session.phase == Phase.APPROVED or page.get_by_text("Approve a FAILED run?").count() > 0,
          30.0, "the approval or the FAIL's reason dialog")  # fmt: skip
    if app.session.phase != Phase.APPROVED:  # a FAIL (e.g. a cell short of D_req) is approved with a reason
        page.get_by_role("dialog").locator("textarea").first.fill("test run on the demo scene")
        page.get_by_role("button", name="Approve despite FAIL").click()
    _wait(lambda: app.session.phase == Phase.APPROVED, 30.0, "the approval to be recorded")
    page.get_by_text(re.compile(r"approved( despite FAIL)? at")).first.wait_for(timeout=10_000)


def run_flow(app: UvApp, page: Page, artifacts: Path, *, run_wall_s: float = 4.0, plan_repeats: int = 0) -> FlowMetrics:
    """Open the page, click 4 corners, choose 99.9 %, plan, execute (~run_wall_s), approve; measure on the way.

    ``plan_repeats`` more "Plan path" clicks (each waited out) are timed after the first one.
    """
    frames: list[tuple[float, bytes | str]] = []
    page.on("websocket", lambda ws: ws.on("framereceived", lambda payload: frames.append((time.monotonic(), payload))))
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Plan path").wait_for(timeout=60_000)
    _wait(lambda: len(app.server.get_clients()) > 0, 20.0, "the page's websocket client")
    client = next(iter(app.server.get_clients().values()))
    _move_camera(client, CAMERA_POSITION_M, CAMERA_LOOK_AT_M)
    _click_corners(app, page, client, artifacts)
    page.get_by_text("plane RMS").wait_for(timeout=10_000)
    page.get_by_role("button", name="99.9 %", exact=True).click()
    _wait(lambda: app.session.settings.reduction_percent == 99.9, 10.0, "the 99.9 % choice")

    latencies = [click_plan(app, page) for _ in range(1 + plan_repeats)]
    page.get_by_text("estimated time").wait_for(timeout=60_000)

    app.session.time_scale = app.session.plan.planned_duration_s / run_wall_s
    pushes0 = app.session.live_pushes
    page.evaluate("window.__raf = 0; (function f() { window.__raf++; requestAnimationFrame(f); })()")
    page.get_by_role("button", name="Execute path").click()
    _wait(lambda: app.session.phase == Phase.EXECUTING, 10.0, "execution to start", page)
    _wait(lambda: app.session.phase == Phase.DONE, 120.0, "execution to finish", page)
    page.get_by_text(re.compile(r"Coverage \d")).first.wait_for(timeout=20_000)
    coverage_text = page.get_by_text(re.compile(r"Coverage \d")).first.inner_text()
    t0, t1 = app.session.executed_between_s or (0.0, 0.0)
    server_pushes = app.session.live_pushes - pushes0
    raf = page.evaluate("window.__raf")
    raf_window_s = time.monotonic() - t0

    # Heat-map frames: the page's websocket frames that carry a new texture for the heat-map node, received
    # while the robot moved (plus a short grace for the last ones in flight).
    during = [(t, raw) for t, raw in frames if t0 <= t <= t1 + 0.3]
    heat_frames = [(t, len(raw)) for t, raw in during if isinstance(raw, bytes) and _has_heatmap(raw)]
    heat = [b for _, b in heat_frames]
    gaps = np.diff([t for t, _ in heat_frames])
    _approve(app, page)
    _move_camera(client, SHOT_CAMERA_POSITION_M, SHOT_CAMERA_LOOK_AT_M)
    time.sleep(1.0)
    artifacts.mkdir(parents=True, exist_ok=True)
    shot = artifacts / "ui_flow.png"
    page.screenshot(path=str(shot))
    assert app.session.decision is not None
    return FlowMetrics(
        plan_click_to_preview_s=latencies[0].click_to_preview_s,
        plan_click_to_path_s=latencies[0].click_to_plan_s,
        plan_latencies=latencies,
        execution_wall_s=t1 - t0,
        frames_during_execution=len(during),
        heatmap_frames=len(heat),
        server_rate_hz=server_pushes / (t1 - t0) if t1 > t0 else 0.0,
        page_fps=raf / raf_window_s,
        heatmap_rate_hz=float(1.0 / np.median(gaps)) if gaps.size else 0.0,
        heatmap_mean_rate_hz=len(heat) / (t1 - t0) if t1 > t0 else 0.0,
        heatmap_bytes_per_frame=float(np.mean(heat)) if heat else 0.0,
        coverage_text=coverage_text,
        report_dir=app.session.decision.report_dir,
        screenshot=shot,
    )


def _has_heatmap(raw: bytes) -> bool:
    return any(m["type"] == "SceneNodeUpdateMessage" and m["name"] == HEATMAP_NODE for m in decode_frame(raw))


def artifacts_dir() -> Path:
    """test-artifacts/ at the repository root (or $UVBOT_ARTIFACTS)."""
    return Path(os.environ.get("UVBOT_ARTIFACTS", Path(__file__).resolve().parents[1] / "test-artifacts"))
