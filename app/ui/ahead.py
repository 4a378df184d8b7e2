"""Work the web app does before the supervisor asks for it: the lanes' preview and the full plan of the request.

The corners and the menu are set before "Plan path" is clicked, and the plan depends on nothing else: the
latest request's preview and plan are computed on background threads meanwhile, so the click finds them
ready (or waits for the one in flight) instead of computing them. Only the latest request is kept.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from app import job
from app.cancel import Cancelled, cancellable
from app.exceptions import UvAppError

T = TypeVar("T")


def request_key(request: job.JobRequest) -> tuple:
    """A hashable value equal for equal requests (arrays by shape and bytes; a lamp file by its content).

    A lamp file edited under the same path is another request: a plan made ahead with the old profile is not
    the plan of the file as it is now (its speed, its predicted dose).
    """
    fields = tuple(
        (f.name, (v.shape, v.tobytes()) if isinstance(v, np.ndarray) else v)
        for f in dataclasses.fields(request)
        for v in (getattr(request, f.name),)
    )
    return (*fields, ("lamp_file_sha256", _file_digest(request.lamp)))


def _file_digest(spec: str) -> str | None:
    """SHA-256 of the file ``spec`` names (None for a built-in lamp's name or a missing file)."""
    path = Path(spec)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
    except OSError:  # unreadable: the plan itself reports it
        return None


class PreviewAhead(Generic[T]):
    """The lanes' preview of the latest request, computed in a background thread before "Plan path" is clicked.

    The corners and the menu are set before the click; the preview depends on nothing else, so the click
    finds it ready (or waits for the one in flight) instead of spending ~0.1 s on it. Only the latest
    request is kept; a failed preview is not kept (the click then computes it and reports the error).
    """

    def __init__(self, compute: Callable[[job.JobRequest], T]) -> None:
        """Start the worker; ``compute(request)`` makes a preview."""
        self._compute = compute
        self._cond = threading.Condition()
        self._wanted: tuple[tuple, job.JobRequest] | None = None
        self._busy: tuple | None = None
        self._done: tuple[tuple, T] | None = None
        self._closed = False
        threading.Thread(target=self._loop, name="uvbot-preview", daemon=True).start()

    def want(self, request: job.JobRequest) -> None:
        """Compute the preview of this request next (a request already done or in flight is not redone)."""
        key = request_key(request)
        with self._cond:
            if key in (self._busy, self._done[0] if self._done else None):
                return
            self._wanted = (key, request)
            self._cond.notify_all()

    def take(self, request: job.JobRequest, timeout_s: float = 30.0) -> T | None:
        """The preview of this request if it is ready, queued or in flight (waited for), else None.

        The wait is never longer than computing it afresh would be (the one in flight finishes first), so
        it is generous: the survey's 940 000-point demo cloud takes ~1.8 s for its first preview, more when
        the machine is busy drawing it.
        """
        key = request_key(request)

        def pending() -> bool:
            return self._busy == key or (self._wanted is not None and self._wanted[0] == key)

        with self._cond:
            self._cond.wait_for(lambda: not pending(), timeout=timeout_s)
            return self._done[1] if self._done is not None and self._done[0] == key else None

    def ready(self, request: job.JobRequest) -> bool:
        """Whether the preview of this request is computed (a click now only shows it)."""
        with self._cond:
            return self._done is not None and self._done[0] == request_key(request)

    def close(self) -> None:
        """Stop the worker."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._closed or self._wanted is not None)
                if self._closed or self._wanted is None:
                    return
                (key, request), self._wanted = self._wanted, None
                self._busy = key
            try:
                done: tuple[tuple, T] | None = (key, self._compute(request))
            except Exception:  # the click computes it again and reports the error
                done = None
            with self._cond:
                self._busy = None
                if done is not None:
                    self._done = done
                self._cond.notify_all()


PLAN_AHEAD_DELAY_S = 0.5
"""A request must stay the same this long before its plan is started ahead of the click [s]: the stream of
updates of a corner being dragged starts no plan, its drop does."""


class PlanAhead(Generic[T]):
    """The full plan of the latest request, computed on a background thread before "Plan path" is clicked.

    A supervisor places the corners, picks the pathogen and the rate, looks, and clicks: the plan (seconds for
    the demo table) is made meanwhile, so the click only draws it. Requests are planned one at a time; a plan
    in flight whose request has changed is cancelled at its next check (``app.cancel``), so a click never
    shares the cores with a stale plan. The click gets the plan of exactly its request, by the same core
    function, or the error that plan raised (kept, so the click reports it at once).
    """

    def __init__(self, compute: Callable[[job.JobRequest], T], *, delay_s: float = PLAN_AHEAD_DELAY_S) -> None:
        """Start the worker; ``compute(request)`` makes a plan."""
        self._compute = compute
        self._delay_s = float(delay_s)
        self._cond = threading.Condition()
        self._wanted: tuple[tuple, job.JobRequest, float] | None = None
        """(key, request, the monotonic time it may start at)."""
        self._busy: tuple[tuple, threading.Event] | None = None
        self._done: tuple[tuple, T | Exception] | None = None
        self._closed = False
        self.cancelled = 0
        """How many plans in flight were cancelled (their request changed)."""
        self._thread = threading.Thread(target=self._loop, name="uvbot-plan-ahead", daemon=True)
        self._thread.start()

    def want(self, request: job.JobRequest, *, now: bool = False) -> None:
        """Plan this request next, after ``delay_s`` without another request (at once with ``now``)."""
        with self._cond:
            self._want(request_key(request), request, now=now)

    def _want(self, key: tuple, request: job.JobRequest, *, now: bool) -> None:
        if self._done is not None and self._done[0] == key:
            return
        if self._busy is not None:
            if self._busy[0] == key and not self._busy[1].is_set():
                self._wanted = None  # the plan in flight is of the latest request
                return
            self._busy[1].set()  # stale: it stops at its next check
        start = time.monotonic() + (0.0 if now else self._delay_s)
        if now and self._wanted is not None and self._wanted[0] == key:
            start = min(start, self._wanted[2])
        self._wanted = (key, request, start)
        self._cond.notify_all()

    def cancel(self) -> None:
        """Plan nothing more ahead: the plan in flight stops, the wanted one is dropped (a run is starting)."""
        with self._cond:
            self._wanted = None
            if self._busy is not None:
                self._busy[1].set()
            self._cond.notify_all()

    def ready(self, request: job.JobRequest) -> bool:
        """Whether this request's plan (or its error) is made: a click now only shows it."""
        with self._cond:
            return self._done is not None and self._done[0] == request_key(request)

    def take(self, request: job.JobRequest) -> T:
        """The plan of this request: ready, in flight (waited for), or made now on the worker.

        Raises:
            What the plan raised (an ``app.exceptions.UvAppError`` for a request that cannot be planned).
        """
        key = request_key(request)
        with self._cond:
            while not self._closed and not (self._done is not None and self._done[0] == key):
                in_flight = self._busy is not None and self._busy[0] == key and not self._busy[1].is_set()
                w = self._wanted
                starting = w is not None and w[0] == key and w[2] <= time.monotonic()
                if not (in_flight or starting):
                    self._want(key, request, now=True)  # (again, if another request cancelled it meanwhile)
                self._cond.wait()
            if self._done is None or self._done[0] != key:
                raise UvAppError("the web app is shutting down: the plan was not made")
            result = self._done[1]
            if isinstance(result, Exception) and not isinstance(result, UvAppError):
                self._done = None  # not the request's own fault: the next click plans it again
        if isinstance(result, Exception):
            raise result
        return result

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the worker: a plan in flight is cancelled, and waited for until its next check (≤ ``timeout_s``)."""
        with self._cond:
            self._closed = True
            if self._busy is not None:
                self._busy[1].set()
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=timeout_s)

    def _next(self) -> tuple[tuple, job.JobRequest, threading.Event] | None:
        """Wait for a wanted request whose start time has come (None once closed)."""
        with self._cond:
            while not self._closed:
                if self._wanted is None:
                    self._cond.wait()
                    continue
                wait_s = self._wanted[2] - time.monotonic()
                if wait_s > 0:
                    self._cond.wait(timeout=wait_s)
                    continue
                (key, request, _), self._wanted = self._wanted, None
                event = threading.Event()
                self._busy = (key, event)
                return key, request, event
            return None

    def _loop(self) -> None:
        while (nxt := self._next()) is not None:
            key, request, event = nxt
            result: T | Exception | None = None
            try:
                with cancellable(event):
                    result = self._compute(request)
            except Cancelled:
                result = None
            except Exception as exc:  # kept: the click raises it (a request that cannot be planned)
                result = exc
            finally:
                with self._cond:
                    self._busy = None
                    if result is None:
                        self.cancelled += 1
                    else:
                        self._done = (key, result)
                    self._cond.notify_all()
