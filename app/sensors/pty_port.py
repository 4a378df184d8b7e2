"""A pseudo-terminal that plays a serial board: the app opens its slave path with pyserial as a device."""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from typing import TYPE_CHECKING

from app.exceptions import SensorStreamError

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self from Python 3.11


class PtyPort:
    """The master end of a pseudo-terminal; ``device_path`` is the slave, a serial device to pyserial.

    The slave is put in raw mode (no echo, no CR/LF translation) and kept open here, so the device
    stays valid while no reader is attached; writes then queue in the kernel until its buffer is
    full, after which they are dropped (or waited for), as a board's USB buffer would.
    """

    def __init__(self) -> None:
        """Create the pseudo-terminal (POSIX only).

        Raises:
            SensorStreamError: The system cannot create one.
        """
        try:
            self._master, self._slave = os.openpty()
        except (OSError, AttributeError) as exc:
            raise SensorStreamError(f"cannot create a pseudo-terminal here ({exc}); a POSIX system is needed") from exc
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.device_path = os.ttyname(self._slave)
        self.lines_written = 0
        self.lines_dropped = 0
        self._closed = False

    def write_line(self, line: bytes, *, wait_s: float = 0.0) -> bool:
        """Write one whole line; if the buffer is full, wait up to ``wait_s`` for room, else drop it.

        A line once started is always finished (a torn line would corrupt the next one).

        Returns:
            Whether the line was written.
        """
        if self._closed:
            return False
        view = memoryview(line)
        deadline = time.monotonic() + wait_s
        started = False
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                n = 0
            except OSError:
                return False
            if n:
                started = True
                view = view[n:]
                continue
            left = deadline - time.monotonic()
            if not started and left <= 0:
                self.lines_dropped += 1
                return False
            select.select([], [self._master], [], max(left, 0.05) if started else left)
        self.lines_written += 1
        return True

    def close(self) -> None:
        """Close both ends; a reader on the slave then sees a disconnect (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class PtyBoard:
    """A board played on a :class:`PtyPort` by a background writer: start, wait until done, stop.

    Subclasses write their lines in :meth:`_play`, returning early once ``_stop`` is set; ``done`` is set
    when it returns. The pty exists from construction on, so a reader can open ``device_path`` before
    ``start()``.
    """

    thread_name = "pty board"
    """Name of the writer thread."""

    def __init__(self) -> None:
        """Create the pseudo-terminal.

        Raises:
            SensorStreamError: The system cannot create one.
        """
        self.port = PtyPort()
        self.device_path = self.port.device_path
        self.done = threading.Event()
        """Set once the writer has finished (played everything, or was stopped)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _play(self) -> None:
        """Write the board's lines to ``self.port`` until done or ``self._stop`` is set."""
        raise NotImplementedError

    def _run(self) -> None:
        try:
            self._play()
        finally:
            self.done.set()

    def start(self) -> Self:
        """Start writing in a background thread."""
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float) -> bool:
        """Block until the writer has finished; False on timeout."""
        return self.done.wait(timeout_s)

    def stop(self) -> None:
        """Stop writing and close the pseudo-terminal (the reader sees a disconnect; idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.port.close()

    def __enter__(self) -> Self:
        """Nothing to do: start explicitly once the reader is open."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop on leaving a ``with`` block."""
        self.stop()
