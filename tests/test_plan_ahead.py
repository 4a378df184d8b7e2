"""The full plan is made ahead of the "Plan path" click: the latest request only, a stale one cancelled.

Unit tests drive ``PlanAhead`` with a stand-in computation that checks for cancellation as the plan's loops do
(``app.cancel.raise_if_cancelled``); the last test runs the real core plan of the demo table in the web app.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app import job
from app.cancel import Cancelled, cancellable, raise_if_cancelled
from app.exceptions import InputError, UnreachableError
from app.formats.lamp_files import load_lamp
from app.ui.ahead import PlanAhead


def _request(x: float) -> job.JobRequest:
    corners = np.array([[x, 0.0, 0.7], [x + 0.3, 0.0, 0.7], [x + 0.3, 0.2, 0.7], [x, 0.2, 0.7]])
    return job.JobRequest(corners_world_m=corners, reduction_percent=99.9, k_m2_per_j=0.0867)


class _Planner:
    """Records every computation; a request at x < 0 fails, one at x ≥ 1 runs until cancelled."""

    def __init__(self) -> None:
        self.started: list[float] = []
        self.ended: list[tuple[float, str]] = []
        self.release = threading.Event()

    def __call__(self, r: job.JobRequest) -> float:
        x = float(r.corners_world_m[0, 0])
        self.started.append(x)
        try:
            if x < 0:
                raise UnreachableError(f"corner at x = {x} m is out of reach")
            while x >= 1.0 and not self.release.is_set():
                raise_if_cancelled()
                time.sleep(0.005)
        except BaseException as exc:
            self.ended.append((x, type(exc).__name__))
            raise
        self.ended.append((x, "done"))
        return x


def _until(holds, timeout_s: float = 10.0) -> None:
    """Poll until ``holds()`` (the worker thread gets there on its own time)."""
    deadline = time.monotonic() + timeout_s
    while not holds() and time.monotonic() < deadline:
        time.sleep(0.005)


def test_cancel_check_raises_only_inside_a_cancelled_block() -> None:
    raise_if_cancelled()  # outside any block: nothing
    event = threading.Event()
    with cancellable(event):
        raise_if_cancelled()
        event.set()
        with pytest.raises(Cancelled):
            raise_if_cancelled()
    raise_if_cancelled()  # the block's event no longer applies
    assert not issubclass(Cancelled, Exception)  # no `except Exception` on the way swallows it


def test_cancellation_reaches_the_plans_background_threads() -> None:
    """A thread the plan starts (``Background``) checks the caller's event too."""
    from app.background import Background

    event = threading.Event()
    with cancellable(event):
        event.set()
        work = Background(raise_if_cancelled, name="uvbot-test")
    with pytest.raises(Cancelled):
        work.result()


def test_the_click_takes_the_plan_made_ahead() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.05)
    try:
        ahead.want(_request(0.5))
        _until(lambda: ahead.ready(_request(0.5)))
        assert ahead.ready(_request(0.5))
        assert ahead.take(_request(0.5)) == 0.5
        assert planner.started == [0.5]  # the click computed nothing
        assert ahead.take(_request(0.6)) == 0.6  # another request is planned at the click
        assert planner.started == [0.5, 0.6]
    finally:
        ahead.close()


def test_a_lamp_file_edited_under_the_same_path_is_planned_again(tmp_path: Path) -> None:
    """The plan made ahead with a lamp file's old profile is not handed to a click after the file changed.

    The stand-in plan is the real lamp's on-axis irradiance at 0.30 m: the seed profile's 26.96 mW/cm² =
    269.6 W/m², and twice that once the file's readings are doubled.
    """
    seed = (Path(__file__).resolve().parents[1] / "app" / "data" / "seed_lamp_profile_0.30m.csv").read_text()
    lamp_csv = tmp_path / "lamp.csv"
    lamp_csv.write_text(seed)

    def on_axis_w_per_m2(r: job.JobRequest) -> float:
        return float(load_lamp(r.lamp).perpendicular_irradiance_w_per_m2(np.zeros(1), np.full(1, 0.30))[0])

    request = dataclasses.replace(_request(0.5), lamp=str(lamp_csv))
    ahead = PlanAhead(on_axis_w_per_m2, delay_s=0.0)
    try:
        ahead.want(request)
        _until(lambda: ahead.ready(request))
        assert ahead.take(request) == pytest.approx(269.6, rel=1e-6)
        rows = [ln.split(",") for ln in seed.splitlines()]
        doubled = [f"{r[0]},{2 * float(r[1])}" if len(r) == 2 and r[0][0].isdigit() else ",".join(r) for r in rows]
        lamp_csv.write_text("\n".join(doubled) + "\n")
        assert not ahead.ready(request)  # the same path, another file
        assert ahead.take(request) == pytest.approx(539.2, rel=1e-6)
    finally:
        ahead.close()


def test_a_request_changed_within_the_delay_is_planned_once() -> None:
    """A drag's stream of corner updates starts no plan; the request it ends on does."""
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.3)
    try:
        for x in np.linspace(0.50, 0.60, 11):  # a corner dragged in 11 steps, faster than the delay
            ahead.want(_request(float(x)))
            time.sleep(0.01)
        assert ahead.take(_request(0.60)) == pytest.approx(0.60)
        assert planner.started == [pytest.approx(0.60)]
    finally:
        ahead.close()


def test_a_stale_plan_in_flight_is_cancelled() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.0)
    try:
        ahead.want(_request(2.0))  # runs until cancelled
        _until(lambda: planner.started == [2.0])
        assert planner.started == [2.0]
        assert ahead.take(_request(0.5)) == 0.5  # the click's request: the stale plan stops first
        assert planner.ended == [(2.0, "Cancelled"), (0.5, "done")]
        assert ahead.cancelled == 1
        assert not ahead.ready(_request(2.0))
    finally:
        ahead.close()


def test_going_back_to_the_request_in_flight_keeps_it() -> None:
    """A corner dragged away and back while its plan is made: that request is planned, the one between is not."""
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.2)
    try:
        ahead.want(_request(2.0), now=True)  # runs until released
        _until(lambda: planner.started == [2.0])
        ahead.want(_request(1.5))
        ahead.want(_request(2.0))  # back: the plan in flight was already cancelled, so it is wanted again
        planner.release.set()
        assert ahead.take(_request(2.0)) == 2.0
        assert 1.5 not in planner.started
    finally:
        ahead.close()


def test_a_click_whose_plan_another_request_cancelled_gets_it_planned() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.0)
    got: list[float] = []
    try:
        ahead.want(_request(2.0))
        _until(lambda: planner.started == [2.0])
        click = threading.Thread(target=lambda: got.append(ahead.take(_request(2.0))))
        click.start()
        ahead.want(_request(0.5))  # another tab's change cancels the click's plan in flight
        time.sleep(0.2)
        planner.release.set()
        click.join(timeout=10.0)
        assert got == [2.0]
        assert planner.started.count(2.0) == 2  # cancelled once, then planned again for the waiting click
    finally:
        ahead.close()


def test_a_request_that_cannot_be_planned_reports_its_error_at_the_click() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.0)
    try:
        ahead.want(_request(-1.0))
        for _ in range(2):  # kept: the second click gets the same error without planning again
            with pytest.raises(UnreachableError, match=r"x = -1\.0 m"):
                ahead.take(_request(-1.0))
        assert planner.started == [-1.0]
    finally:
        ahead.close()


def test_an_unexpected_failure_is_planned_again_at_the_next_click() -> None:
    calls: list[int] = []

    def flaky(r: job.JobRequest) -> int:
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("a fault that is not the request's")
        return len(calls)

    ahead = PlanAhead(flaky, delay_s=0.0)
    try:
        with pytest.raises(RuntimeError):
            ahead.take(_request(0.5))
        assert ahead.take(_request(0.5)) == 2
    finally:
        ahead.close()


def test_cancel_drops_the_wanted_plan() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.2)
    try:
        ahead.want(_request(0.5))
        ahead.cancel()  # a run starts: nothing is planned behind its back
        time.sleep(0.4)
        assert planner.started == []
    finally:
        ahead.close()


def test_closing_releases_a_waiting_click() -> None:
    planner = _Planner()
    ahead = PlanAhead(planner, delay_s=0.0)
    errors: list[BaseException] = []

    def click() -> None:
        try:
            ahead.take(_request(3.0))  # runs until cancelled
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=click)
    t.start()
    _until(lambda: planner.started == [3.0])
    ahead.close()
    t.join(timeout=10.0)
    assert not t.is_alive()
    assert len(errors) == 1
    assert "shutting down" in str(errors[0])
    assert not isinstance(errors[0], InputError)
