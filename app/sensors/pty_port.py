"""A pseudo-terminal that plays a serial board: the app opens its slave path with pyserial as a device."""

from __future__ import annotations

import os
import select
import time
import tty

from app.exceptions import SensorStreamError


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
