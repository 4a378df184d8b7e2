"""Cooperative cancellation: a computation nobody waits for any more stops at its next check.

The web app plans the supervisor's request ahead of the "Plan path" click (``app.ui.session.PlanAhead``); when
the request changes meanwhile, that plan is of no use and would hold both cores for seconds. Its thread runs it
inside :func:`cancellable`; the long loops call :func:`raise_if_cancelled` (the dose accumulator once per chunk of
sub-steps, every few milliseconds; the plan between its stages), which raises :class:`Cancelled` once the event is
set. Outside :func:`cancellable` the check does nothing. Threads started by ``app.background.Background``
inherit the caller's event (they run in a copy of its context).
"""

from __future__ import annotations

import contextlib
import contextvars
import threading
from collections.abc import Iterator

_EVENT: contextvars.ContextVar[threading.Event | None] = contextvars.ContextVar("uvbot_cancel", default=None)


class Cancelled(BaseException):
    """The computation was cancelled by its caller: not an error, nothing to report.

    A BaseException (as KeyboardInterrupt), so that no ``except Exception`` on the way swallows it.
    """


@contextlib.contextmanager
def cancellable(event: threading.Event) -> Iterator[None]:
    """Run the block so that :func:`raise_if_cancelled` raises once ``event`` is set."""
    token = _EVENT.set(event)
    try:
        yield
    finally:
        _EVENT.reset(token)


def raise_if_cancelled() -> None:
    """Raise :class:`Cancelled` if the running computation's event is set (no-op outside :func:`cancellable`)."""
    event = _EVENT.get()
    if event is not None and event.is_set():
        raise Cancelled
