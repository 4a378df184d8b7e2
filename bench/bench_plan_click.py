"""Benchmark: "Plan path" click → the whole demo table's full plan drawn in headless Chromium (issue 15: ≤ 1.5 s).

The supervisor's flow on the demo scene: "Suggested corners" (the whole table top), 99.9 % Ebola Sudan (the
default), then "Plan path". Each round drags corner 0 by 1 mm (a new request: no round reuses another's plan)
and times two clicks in the page (click event → the first WebGL frame with the full plan's path:
``tests.browser_flow.click_plan``, as bench_ui):

* ``after_pause``: the click comes once the supervisor has looked for as long as the plan takes (the web app's
  plan made ahead of the click is ready: ``Session.plan_ready``); how long that took from the drag is printed.
* ``at_once``: the click comes right after the drag (no head start: the click's plan is made from nothing).

With the app's default settings (shadow passes on); ``--no-shadow-passes`` turns them off in the menu first.
The machine's load average is printed with the figures.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROUNDS = 3
SHADOW_PASSES = "--no-shadow-passes" not in sys.argv[1:]
TARGET_S = 1.5


def _drag(app: object, dx_m: float) -> None:
    session = app.session  # type: ignore[attr-defined]
    session.move_corner(0, session.corners[0] + np.array([dx_m, 0.0, 0.0]))


def main() -> None:
    from app.ui.server import start
    from tests.browser_flow import (
        CAMERA_LOOK_AT_M,
        CAMERA_POSITION_M,
        CHROMIUM,
        _move_camera,
        _wait,
        chromium_page,
        click_plan,
    )

    if not CHROMIUM.exists():
        print(json.dumps({"name": "plan_click_demo_table", "skipped": f"{CHROMIUM} absent"}))
        return
    load0 = os.getloadavg()[0]
    rounds = []
    with warnings.catch_warnings(), tempfile.TemporaryDirectory() as tmp:
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        with contextlib.redirect_stdout(sys.stderr):
            server, app = start("demo", host="127.0.0.1", port=0, report_root=Path(tmp))
        try:
            with chromium_page() as (_, page):
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                page.get_by_role("button", name="Plan path").wait_for(timeout=60_000)
                _wait(lambda: len(server.get_clients()) > 0, 20.0, "the page's websocket client")
                _move_camera(next(iter(server.get_clients().values())), CAMERA_POSITION_M, CAMERA_LOOK_AT_M)
                if not SHADOW_PASSES:
                    app.session.update_settings(shadow_passes=False)
                page.get_by_role("button", name="Suggested corners").click()
                _wait(lambda: len(app.session.corners) >= 3, 30.0, "the suggested corners")
                for k in range(ROUNDS):
                    _drag(app, 0.001)
                    t0 = time.monotonic()
                    _wait(app.session.plan_ready, 120.0, "the plan made ahead of the click")
                    ready_s = time.monotonic() - t0
                    paused = click_plan(app, page)
                    _drag(app, 0.001)
                    at_once = click_plan(app, page)
                    rounds.append({
                        "plan_made_ahead_after_drag_s": round(ready_s, 3),
                        "after_pause_click_to_plan_drawn_s": round(paused.click_to_plan_s, 3),
                        "after_pause_server_s": round(paused.server_plan_s, 3),
                        "at_once_click_to_plan_drawn_s": round(at_once.click_to_plan_s, 3),
                        "at_once_server_s": round(at_once.server_plan_s, 3),
                    })  # fmt: skip
                    print(f"round {k}: {rounds[-1]}", file=sys.stderr)
                corners = len(app.session.corners)
                planning_s = app.session.plan.planning_time_s if app.session.plan is not None else None
        finally:
            app.close()
            with contextlib.redirect_stdout(sys.stderr):
                server.stop()

    def med(key: str) -> float:
        return round(float(np.median([r[key] for r in rounds])), 3)

    print(json.dumps({
        "name": "plan_click_demo_table",
        "shadow_passes": SHADOW_PASSES,
        "corners": corners,
        "last_planning_time_s": None if planning_s is None else round(planning_s, 3),
        "rounds": rounds,
        "after_pause_click_to_plan_drawn_median_s": med("after_pause_click_to_plan_drawn_s"),
        "at_once_click_to_plan_drawn_median_s": med("at_once_click_to_plan_drawn_s"),
        "plan_made_ahead_after_drag_median_s": med("plan_made_ahead_after_drag_s"),
        "load_average_1min_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "target_click_to_plan_drawn_s": TARGET_S,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
