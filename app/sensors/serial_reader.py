"""The UV sensor array over serial (pyserial): a background reader with a thread-safe snapshot."""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import serial

from app.exceptions import InputError, SensorStreamError
from app.sensors.stream import SensorStreamDecoder, StreamSettings

FloatArray = npt.NDArray[np.float64]

PORT_HELP = "a device path (/dev/ttyACM0, COM3), loop://, socket://HOST:PORT or rfc2217://HOST:PORT"


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorSnapshot:
    """What the reader knows at one instant; arrays are copies, safe to keep."""

    url: str
    """The port URL being read (or the reader's label, e.g. a replayed file)."""
    time_s: float
    """Host time of the latest good line, seconds since ``start()`` (nan before the first) [s]."""
    elapsed_s: float
    """Seconds since ``start()`` [s]."""
    dose_j_per_m2: FloatArray
    """Total dose of each sensor, resets included, shape (count,) [J/m²]."""
    irradiance_w_per_m2: FloatArray
    """Latest irradiance of each sensor (dose mode: the dose rate over a short window), shape (count,) [W/m²]."""
    lines_ok: int
    lines_bad: int
    """Lines that were not ``count`` numbers, or contradicted the cumulative doses."""
    resets: int
    """Board resets seen (doses dropped back towards 0; the earlier totals were kept)."""
    resyncs: int
    """Times the reader followed consistent new lines after a corrupt accepted one."""
    gaps: int
    """Irradiance mode: silences longer than ``max_gap_s`` not integrated across."""
    disconnects: int
    reconnects: int
    connected: bool
    last_error: str | None
    """The latest port error (open failure or disconnect), None if none yet."""
    last_bad_line: str | None
    """The first 60 characters of the latest bad line."""
    bad_field_counts: tuple[tuple[int, int], ...]
    """(numbers per line, how many lines) for bad lines made only of numbers, most common first."""

    @property
    def count(self) -> int:
        """Number of sensors."""
        return int(self.dose_j_per_m2.shape[0])

    def raise_if_unusable(self) -> None:
        """Raise when the stream gave no good line, saying why (silence, garbage, count mismatch).

        Raises:
            SensorStreamError: No good line was read.
        """
        if self.lines_ok > 0:
            return
        if self.lines_bad == 0:
            why = f"; last port error: {self.last_error}" if self.last_error else ""
            raise SensorStreamError(
                f"no data from '{self.url}' in {self.elapsed_s:.1f} s{why}: expected one line of {self.count}"
                " comma-separated numbers per loop (check the port, the cable and --baud; the paper's board uses 19200)"
            )
        if self.bad_field_counts:
            n, k = self.bad_field_counts[0]
            if n != self.count and k >= 0.5 * self.lines_bad:
                raise SensorStreamError(
                    f"sensor count mismatch on '{self.url}': the stream has {n} values per line but --count is"
                    f" {self.count}; allowed: the number the board prints per line (here --count {n})"
                )
        raise SensorStreamError(
            f"'{self.url}' sent {self.lines_bad} lines and none was {self.count} comma-separated numbers"
            f" (e.g. {self.last_bad_line!r}); check --baud (19200 for the paper's board) and --mode/--count"
        )


class SensorArrayReader:
    """Reads a UV sensor array's line stream in a background thread, reconnecting after disconnects.

    Example:
        reader = SensorArrayReader("/dev/ttyACM0").start()
        ...
        snap = reader.snapshot()   # any thread, any time
        reader.stop()
    """

    def __init__(
        self,
        url: str,
        *,
        baud: int = 19200,
        count: int = 15,
        mode: str = "dose",
        unit: str | None = None,
        sample_period_s: float | None = None,
        reconnect: bool = True,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        read_timeout_s: float = 0.05,
        settings: StreamSettings | None = None,
        label: str | None = None,
    ) -> None:
        """Configure (nothing is opened until ``start``).

        Args:
            url: Port for ``serial.serial_for_url``: a device path, loop://, socket://, rfc2217://.
            baud: Baud rate [bit/s] (19200 for the paper's board).
            count: Sensors per line.
            mode: "dose" (cumulative J/m² lines) or "irradiance" (instantaneous readings to integrate).
            unit: Printed unit (J/m2 or mJ/cm2; mW/cm2 or W/m2); None for the mode's default.
            sample_period_s: Fixed time per line [s] instead of host timestamps (irradiance mode).
            reconnect: Reopen the port after a disconnect (with exponential backoff).
            backoff_initial_s: First wait before reopening [s]; doubles up to ``backoff_max_s``.
            backoff_max_s: Longest wait between reopen attempts [s].
            read_timeout_s: Port read timeout [s]; bounds how fast ``stop`` returns.
            settings: Full decoder settings; when given, count/mode/unit/sample_period_s are ignored.
            label: Name of the source in messages and exports (default: the URL), e.g. a replayed file.

        Raises:
            InputError: A value is out of range.
        """
        if not isinstance(url, str) or not url.strip():
            raise InputError(f"port {url!r} is not allowed: give {PORT_HELP}")
        if not (isinstance(baud, int) and baud > 0):
            raise InputError(f"baud rate {baud!r} is not allowed: it must be a positive integer such as 19200")
        if not (0 < backoff_initial_s <= backoff_max_s) or not read_timeout_s > 0:
            raise InputError("backoff times and the read timeout must be > 0, initial ≤ max")
        self.url = url
        self.label = label or url
        self.baud = baud
        self.settings = settings or StreamSettings(count=count, mode=mode, unit=unit, sample_period_s=sample_period_s)
        self._reconnect = reconnect
        self._backoff = (backoff_initial_s, backoff_max_s)
        self._timeout_s = read_timeout_s
        self._decoder = SensorStreamDecoder(self.settings)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: Any = None  # a pyserial port of any URL handler (their stubs lack a common in_waiting)
        self._t0 = time.monotonic()
        self._connected = False
        self._disconnects = 0
        self._reconnects = 0
        self._last_error: str | None = None
        self._lines_seen = 0

    def _open(self) -> Any:
        try:
            return serial.serial_for_url(self.url, baudrate=self.baud, timeout=self._timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SensorStreamError(f"cannot open sensor port '{self.url}' ({exc}); give {PORT_HELP}") from exc

    def start(self) -> SensorArrayReader:
        """Open the port (synchronously, so a bad port fails here) and start reading.

        Raises:
            SensorStreamError: The port cannot be opened.
        """
        if self._thread is not None:
            return self
        self._port = self._open()
        self._t0 = time.monotonic()
        self._connected = True
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"uv-sensors {self.url}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop reading and close the port (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close()
        with self._cond:
            self._decoder.settle()

    def __enter__(self) -> SensorArrayReader:
        """Start on entering a ``with`` block."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop on leaving it."""
        self.stop()

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
        with self._cond:
            self._connected = False

    def _run(self) -> None:
        wait_s = self._backoff[0]
        while not self._stop.is_set():
            if self._port is None:
                try:
                    self._port = self._open()
                except SensorStreamError as exc:
                    with self._cond:
                        self._last_error = str(exc)
                    self._stop.wait(wait_s)
                    wait_s = min(2 * wait_s, self._backoff[1])
                    continue
                wait_s = self._backoff[0]
                with self._cond:
                    self._connected = True
                    self._reconnects += 1
                    self._decoder.drop_partial()
                    self._cond.notify_all()
            try:
                waiting = self._port.in_waiting
                data = self._port.read(waiting if waiting else 1)
            except (serial.SerialException, OSError) as exc:  # unplugged, hung up, link lost
                with self._cond:
                    self._last_error = f"'{self.url}' disconnected: {exc}"
                    self._disconnects += 1
                    self._connected = False
                    self._cond.notify_all()
                self._close()
                if not self._reconnect:
                    return
                continue
            if data:
                now = time.monotonic() - self._t0
                with self._cond:
                    before = self._decoder.lines_ok + self._decoder.lines_bad
                    self._decoder.feed(data, now)
                    if self._decoder.lines_ok + self._decoder.lines_bad != before:
                        self._cond.notify_all()

    def snapshot(self) -> SensorSnapshot:
        """The current totals and stream health (thread-safe; copies)."""
        with self._cond:
            d = self._decoder
            return SensorSnapshot(
                url=self.label,
                time_s=d.last_time_s,
                elapsed_s=time.monotonic() - self._t0,
                dose_j_per_m2=d.dose_j_per_m2.copy(),
                irradiance_w_per_m2=np.asarray(d.irradiance_w_per_m2, dtype=np.float64).copy(),
                lines_ok=d.lines_ok,
                lines_bad=d.lines_bad,
                resets=d.resets,
                resyncs=d.resyncs,
                gaps=d.gaps,
                disconnects=self._disconnects,
                reconnects=self._reconnects,
                connected=self._connected,
                last_error=self._last_error,
                last_bad_line=d.last_bad_line,
                bad_field_counts=tuple(d.bad_field_counts.most_common()),
            )

    def history(self) -> tuple[FloatArray, FloatArray]:
        """Host times [s] (K,) and total doses [J/m²] (K, count) of the good lines so far (thread-safe)."""
        with self._cond:
            return self._decoder.history()

    def wait_for_lines(self, n_lines: int, timeout_s: float) -> bool:
        """Block until at least ``n_lines`` lines (good or bad) were read; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._decoder.lines_ok + self._decoder.lines_bad < n_lines:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def wait_until(self, predicate: Callable[[SensorSnapshot], bool], timeout_s: float) -> bool:
        """Block until ``predicate(snapshot)`` holds (checked at each new line or state change)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self.snapshot()):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with self._cond:
                self._cond.wait(min(left, 0.05))


def reference_power_factor(
    reader: SensorArrayReader,
    sensor_index: int,
    nominal_w_per_m2: float,
    *,
    min_factor: float = 0.05,
    max_factor: float = 1.0,
    stale_after_s: float = 0.5,
) -> Callable[[float], float]:
    """A lamp power factor fed by a reference sensor at a fixed place relative to the lamp.

    The factor is the sensor's current irradiance over its reading at full output, clipped to
    [min_factor, max_factor]. ``max_factor`` defaults to 1: a brighter reading never makes the robot
    go faster than planned (the safe side). When the reading is stale (disconnected, or no line for
    ``stale_after_s``) the last good factor is held; before any reading it is 1 (the plan's assumption).

    Args:
        reader: A started reader.
        sensor_index: 0-based index of the reference sensor on the array.
        nominal_w_per_m2: The reference sensor's reading at the lamp's full output [W/m²].
        min_factor: Lowest factor returned (keeps the robot from stalling on a dark reading).
        max_factor: Highest factor returned.
        stale_after_s: Age beyond which a reading is not trusted [s].

    Returns:
        f(time_s) -> relative output; the time is accepted for the power-factor signature and ignored
        (the sensor measures the output now).

    Raises:
        InputError: The index or the nominal reading is out of range.
    """
    count = reader.settings.count
    if not (isinstance(sensor_index, int) and 0 <= sensor_index < count):
        raise InputError(f"reference sensor index {sensor_index!r} is not allowed: use 0..{count - 1}")
    if not (nominal_w_per_m2 > 0 and math.isfinite(nominal_w_per_m2)):
        raise InputError(f"nominal reference irradiance {nominal_w_per_m2} W/m² is not allowed: it must be > 0")
    if not 0 < min_factor <= max_factor:
        raise InputError(f"factor bounds [{min_factor}, {max_factor}] are not allowed: need 0 < min ≤ max")
    held = collections.deque([1.0], maxlen=1)

    def factor(time_s: float) -> float:
        snap = reader.snapshot()
        fresh = snap.connected and snap.lines_ok > 0 and snap.elapsed_s - snap.time_s <= stale_after_s
        if fresh:
            e = float(snap.irradiance_w_per_m2[sensor_index])
            held.append(float(np.clip(e / nominal_w_per_m2, min_factor, max_factor)))
        return held[0]

    return factor
