"""Work started on another thread and waited for later: the other core of the machine meanwhile.

Only work that shares nothing mutable with what the caller does meanwhile is started this way (the real
surface's samples, the scene's occluder, the real surface's dose map), so a plan is the same bit for bit as
when it ran in turn. The thread is not a daemon: an interrupted caller (Ctrl-C, SIGTERM) raises at once, and
the process ends once the work has (seconds): native code (Embree, OpenMP) cut off at exit made the exit status
1 instead of 130 in about a third of interrupted ``uvbot plan`` runs.
"""

from __future__ import annotations

import contextvars
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class Background(Generic[T]):
    """``fn(*args)`` running on another thread; :meth:`result` waits for it and returns or raises what it did."""

    def __init__(self, fn: Callable[..., T], *args: object, name: str = "uvbot-background") -> None:
        """Start ``fn(*args)`` on a thread called ``name``."""
        self._value: T | None = None
        self._error: BaseException | None = None
        # In a copy of the caller's context: a cancellable caller's event (app.cancel) reaches the work too.
        context = contextvars.copy_context()
        self._thread = threading.Thread(target=context.run, args=(self._run, fn, args), name=name, daemon=False)
        self._thread.start()

    def _run(self, fn: Callable[..., T], args: tuple[object, ...]) -> None:
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to the caller by result()
            self._error = exc

    def failed(self) -> bool:
        """Wait for the work to end; whether it raised."""
        self._thread.join()
        return self._error is not None

    def result(self) -> T:
        """Wait for the work to end; its value, or its error raised here."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value  # type: ignore[return-value]


def run_shared(tasks: list[Callable[[], object]], *, name: str) -> None:
    """Run the tasks on this thread and one other, each thread taking the next task not yet begun.

    Once a task raises, no further task begins; the first error is raised here after both threads stopped.
    """
    lock, pending, stop = threading.Lock(), iter(tasks), threading.Event()

    def work() -> None:
        while not stop.is_set():
            with lock:
                task = next(pending, None)
            if task is None:
                return
            try:
                task()
            except BaseException:
                stop.set()
                raise

    other = Background(work, name=name)
    try:
        work()
    except BaseException:
        other.failed()  # nothing of this map is left running
        raise
    other.result()
