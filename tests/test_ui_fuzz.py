"""A fuzz pass over the web app's callbacks through a real websocket tab (issue 16).

Random values for every control (in range, out of range, NaN, garbage options), random click rays and
corner drags, sent as the page sends them: the server stays up, no callback dies outside our guard (no
uncaught thread exception, no error logged as an unexpected failure), and errors reach the tab as
notifications.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import viser

from app.ui.server import UvApp
from app.ui.session import Phase
from tests.app_runner import running_app
from tests.viser_ws import WsTab

ACTIONS = 160
SEED = 16


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvApp]:
    """The app on a small scanned table (fast to load), its reports and history in a temporary folder."""
    d = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.3, -0.4], [1.1, 0.4], (30_000, 2))
    np.savez(d / "table.npz", points=np.column_stack([xy, 0.72 + rng.normal(0, 0.001, len(xy))]))
    with running_app(str(d / "table.npz"), report_root=d / "reports", time_scale=1000.0,
                     db=f"sqlite:///{d / 'history.sqlite3'}") as (_, app):  # fmt: skip
        yield app


def _handles(app: UvApp) -> list[Any]:
    """Every input and button of the page, from the panels that build it."""
    out = []
    for owner in (app.panel, app.safety, app.sensors, app.history):
        for name in sorted(vars(owner)):
            h = getattr(owner, name)
            if name.startswith("gui_") and isinstance(h, viser.GuiInputHandle | viser.GuiButtonHandle):
                out.append(h)
    return out


def _random_value(h: Any, rng: np.random.Generator) -> Any:  # noqa: PLR0911 - one return per control kind
    """A value for ``h``: usually valid, sometimes out of range, NaN or of the wrong kind."""
    kind = type(h).__name__
    odd = rng.random() < 0.3
    if "Button" in kind and "Group" not in kind:
        return True
    if "ButtonGroup" in kind or "Dropdown" in kind:
        options = list(h._impl.props.options) if hasattr(h._impl.props, "options") else []
        return "no such option" if odd or not options else options[int(rng.integers(len(options)))]
    if "Checkbox" in kind:
        return bool(rng.integers(2))
    if "Slider" in kind or "Number" in kind:
        lo = getattr(h, "min", None)
        hi = getattr(h, "max", None)
        lo = -10.0 if lo is None else float(lo)
        hi = 10.0 if hi is None else float(hi)
        if odd:
            return float(rng.choice([math.nan, math.inf, -1e9, 1e9, lo - 1.0, hi + 1.0]))
        return float(rng.uniform(lo, hi))
    if "Text" in kind:
        return str(rng.choice(["", "x" * 300, "covid", "Ebloa", "\x00", "1e308", "robert'); drop table"]))
    return h.value


def _viser_refuses_nan(text: str) -> bool:
    """Viser's own message handler rejects a NaN or ±inf for an integer-stepped number before any callback of ours.

    A page never sends that (its inputs hold numbers); a hostile client gets its one message dropped, logged
    by asyncio, and the server goes on (checked below with a fresh tab). Nothing of ours to guard.
    """
    return "_handle_incoming_message" in text and (
        "cannot convert float NaN to integer" in text or "cannot convert float infinity to integer" in text
    )


@pytest.fixture
def failures(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """Uncaught thread exceptions and errors logged as unexpected failures, while the test runs."""
    found: list[str] = []

    def hook(args: threading.ExceptHookArgs) -> None:
        found.append(f"thread {args.thread.name if args.thread else '?'}: {args.exc_type.__name__}: {args.exc_value}")

    monkeypatch.setattr(threading, "excepthook", hook)

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            text = record.getMessage()
            if record.levelno >= logging.ERROR and not _viser_refuses_nan(text):
                found.append(f"log {record.name}: {text} {record.exc_info and record.exc_info[1]!r}")

    handler = Collect()
    logging.getLogger().addHandler(handler)
    yield found
    logging.getLogger().removeHandler(handler)


def test_random_input_keeps_the_server_up_and_errors_become_notifications(fuzz_app: UvApp, failures: list[str]) -> None:
    """160 random control values, clicks and drags: no unguarded failure, the tab told of errors, server up."""
    rng = np.random.default_rng(SEED)
    tab = WsTab(fuzz_app.server.get_port())
    assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
    handles = _handles(fuzz_app)
    assert len(handles) > 15
    try:
        for _ in range(ACTIONS):
            r = rng.random()
            if r < 0.6:
                h = handles[int(rng.integers(len(handles)))]
                if h.disabled:
                    continue
                value = _random_value(h, rng)
                if isinstance(h, viser.GuiButtonHandle):
                    tab.click_button(h)
                else:
                    tab.set_value(h, value)
            elif r < 0.85:
                origin = rng.uniform([-1, -1, 0.0], [2, 1, 3.0])
                direction = rng.normal(size=3)
                if rng.random() < 0.1:
                    direction = np.array([math.nan, 0.0, 0.0])
                tab.click_scene(tuple(origin), tuple(direction / (np.linalg.norm(direction) or 1.0)))
            else:
                corner = int(rng.integers(0, 6))
                tab.drag_handle(f"/region/corner_{corner}", tuple(rng.uniform([-1, -1, 0], [2, 1, 2])))
            time.sleep(float(rng.uniform(0.0, 0.05)))
        if fuzz_app.session.phase == Phase.EXECUTING:
            fuzz_app.session.stop()
        fuzz_app.session.wait_idle(60.0)
        time.sleep(0.5)
    finally:
        tab.close()
    assert not failures, "\n".join(failures[:10])
    notes = tab.of_type("NotificationShowMessage")
    assert notes, "the fuzzing's errors (bad options, clicks into the void) reach the tab"
    fresh = WsTab(fuzz_app.server.get_port())  # the server still serves a new tab its page
    try:
        assert fresh.wait_for(lambda: len(fresh.of_type("GuiButtonMessage")) > 5)
    finally:
        fresh.close()


def test_find_pathogen_matches_as_the_cli_does(fuzz_app: UvApp) -> None:
    """'covid' sets the SARS-CoV-2 entry; 'virus' is refused in the tab with the candidates, the setting kept."""
    # The fuzz test before may have left a plan running or an execution started by a late click: settings
    # are refused while the robot executes, so stop it and let a running plan finish first.
    for _ in range(3):
        fuzz_app.session.stop()
        assert fuzz_app.session.wait_idle(120.0)
        time.sleep(1.0)
    tab = WsTab(fuzz_app.server.get_port())
    try:
        assert tab.wait_for(lambda: len(tab.of_type("GuiButtonMessage")) > 5)
        p = fuzz_app.panel
        tab.set_value(p.gui_pathogen_query, "covid")
        assert tab.wait_for(lambda: p.gui_pathogen_query.value == "covid")
        tab.click_button(p.gui_pathogen_find)
        assert tab.wait_for(lambda: fuzz_app.session.settings.pathogen.startswith("SARS-CoV-2 · "))
        assert tab.wait_for(lambda: p.gui_pathogen.value.startswith("SARS-CoV-2 · "))  # the dropdown shows it
        tab.set_value(p.gui_pathogen_query, "virus")
        assert tab.wait_for(lambda: p.gui_pathogen_query.value == "virus")
        tab.click_button(p.gui_pathogen_find)
        bodies = lambda: [m["props"]["body"] for m in tab.of_type("NotificationShowMessage")]  # noqa: E731
        assert tab.wait_for(lambda: any("'virus' is ambiguous" in b and "Vaccinia virus" in b for b in bodies()))
        assert fuzz_app.session.settings.pathogen.startswith("SARS-CoV-2 · ")
    finally:
        tab.close()
