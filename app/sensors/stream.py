"""Decoding the UV sensor array's line protocol: parsing, board resets, resyncs and dose integration."""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]

MODES = ("dose", "irradiance")
UNIT_TO_SI: dict[str, dict[str, float]] = {
    "dose": {"J/m2": 1.0, "mJ/cm2": 10.0},
    "irradiance": {"mW/cm2": 10.0, "W/m2": 1.0},
}
"""Per mode, the units a stream may print and the factor to SI (J/m², W/m²)."""
DEFAULT_UNIT = {"dose": "J/m2", "irradiance": "mW/cm2"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class StreamSettings:
    """How to read one sensor array's stream of comma-separated lines."""

    count: int = 15
    """Sensors per line (the paper's bar has 15)."""
    mode: str = "dose"
    """"dose": each line holds the board's cumulative doses; "irradiance": instantaneous readings."""
    unit: str | None = None
    """Unit the board prints (see ``UNIT_TO_SI``); None means J/m2 for dose, mW/cm2 for irradiance."""
    sample_period_s: float | None = None
    """Fixed time per line [s] (the board's loop period) instead of the host's arrival timestamps."""
    max_gap_s: float = 0.5
    """Irradiance mode: a longer silence between lines is not integrated across [s] (counted in gaps)."""
    reset_fraction: float = 0.5
    """A line whose sum falls below this fraction of the previous line's sum is a board reset."""
    decrease_tol_j_per_m2: float = 0.02
    """Cumulative doses may fall by this much (two print steps of 0.01) without being a decrease [J/m²]."""
    resync_lines: int = 3
    """After this many consistent lines that contradict the last accepted one, trust the new lines."""
    max_line_bytes: int = 1024
    """A line longer than this without a newline is garbage (a wrong baud rate produces such streams)."""
    irradiance_window_s: float = 0.25
    """Dose mode: window of the irradiance estimate (dose increase over time) [s]."""
    max_history: int = 400_000
    """Lines kept for export; beyond this the history is thinned by 2 (the whole run stays, coarser)."""

    def __post_init__(self) -> None:
        """Validate and normalise the fields."""
        if self.mode not in MODES:
            raise InputError(f"sensor stream mode '{self.mode}' is not one of {list(MODES)}")
        if not (isinstance(self.count, int) and 1 <= self.count <= 256):
            raise InputError(f"sensor count {self.count!r} is not allowed: it must be an integer in 1..256")
        unit = DEFAULT_UNIT[self.mode] if self.unit is None else self.unit
        if unit not in UNIT_TO_SI[self.mode]:
            raise InputError(
                f"unit '{unit}' is not allowed in {self.mode} mode: use one of {list(UNIT_TO_SI[self.mode])}"
            )
        object.__setattr__(self, "unit", unit)
        if self.sample_period_s is not None and not self.sample_period_s > 0:
            raise InputError(f"sample period {self.sample_period_s} s is not allowed: it must be > 0 or None")
        for name in ("max_gap_s", "decrease_tol_j_per_m2", "irradiance_window_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} = {getattr(self, name)} is not allowed: it must be > 0")
        if not 0 < self.reset_fraction < 1:
            raise InputError(f"reset_fraction = {self.reset_fraction} is not allowed: it must be in (0, 1)")
        if self.resync_lines < 1 or self.max_line_bytes < 16 or self.max_history < 2:
            raise InputError("resync_lines must be ≥ 1, max_line_bytes ≥ 16 and max_history ≥ 2")

    @property
    def to_si(self) -> float:
        """Factor from the printed unit to J/m² (dose) or W/m² (irradiance)."""
        return UNIT_TO_SI[self.mode][str(self.unit)]


def parse_numbers(line: bytes) -> list[float] | None:
    """The comma-separated numbers of one line, or None when any field is not a finite number ≥ 0."""
    try:
        text = line.decode("ascii").strip()
    except UnicodeDecodeError:
        return None
    fields = [f.strip() for f in text.split(",")]
    if fields and fields[-1] == "" and len(fields) > 1:
        fields.pop()  # a trailing comma ("1.2, 3.4,") is a firmware habit, not a missing value
    try:
        values = [float(f) for f in fields]
    except ValueError:
        return None
    if not all(math.isfinite(v) and v >= 0 for v in values):
        return None
    return values


class SensorStreamDecoder:
    """Turns the raw bytes of a sensor stream into per-sensor total doses (not thread-safe by itself).

    Dose mode: the board prints cumulative doses, which never decrease. A line that decreases is
    held back. If the stream comes back to the earlier level, the dip was a corrupt line (a dropped
    byte) and stays counted bad. If the drop was board-wide (most lit sensors fell, and the sum fell
    below ``reset_fraction`` of before) and the next line confirms it, the board reset (power
    glitch, or the DTR pulse of a re-opened USB port): the totals from before are kept as an offset
    and the new counts are added on. If only a few sensors fell and ``resync_lines`` consistent
    lines confirm it, the previously accepted line was the corrupt one (a spike) and the decoder
    follows the new lines.
    Irradiance mode: readings are integrated over time (trapezoid between consecutive lines, host
    timestamps or a fixed period), never across a gap longer than ``max_gap_s``.
    """

    def __init__(self, settings: StreamSettings) -> None:
        """Start with no lines and zero doses."""
        self.settings = settings
        n = settings.count
        self._buf = bytearray()
        self._offset = np.zeros(n)
        self._prev: FloatArray | None = None  # last accepted printed values, SI
        self._prev_t: float | None = None
        self._pending: list[FloatArray] = []
        self._window: collections.deque[tuple[float, FloatArray]] = collections.deque()
        self.dose_j_per_m2 = np.zeros(n)
        self.irradiance_w_per_m2 = np.zeros(n)
        self.lines_ok = 0
        self.lines_bad = 0
        self.resets = 0
        self.resyncs = 0
        self.gaps = 0
        self.last_time_s = math.nan
        self.last_bad_line: str | None = None
        self.bad_field_counts: collections.Counter[int] = collections.Counter()
        """For bad lines made only of numbers: how many numbers they held (a count mismatch shows here)."""
        self._times: list[float] = []
        self._doses: list[FloatArray] = []
        self._stride = 1
        self._skip = 0

    def feed(self, data: bytes, time_s: float) -> int:
        """Process received bytes (any split, partial lines kept for the next call); returns new good lines.

        A line ends at LF, CR or CR LF (a CR LF gives a blank line, which is ignored).
        """
        self._buf.extend(data.replace(b"\r", b"\n"))
        good = 0
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                break
            line = bytes(self._buf[:i])
            del self._buf[: i + 1]
            good += self._line(line, time_s)
        if len(self._buf) > self.settings.max_line_bytes:
            self._bad(bytes(self._buf[:60]), None)
            self._buf.clear()
        return good

    def drop_partial(self) -> None:
        """Forget an unfinished line and the irradiance integration state (call on reconnect)."""
        self._buf.clear()
        self._prev_t = None
        self._window.clear()

    def history(self) -> tuple[FloatArray, FloatArray]:
        """Host times [s] (K,) and total doses [J/m²] (K, count) of the accepted lines kept so far."""
        if not self._times:
            return np.zeros(0), np.zeros((0, self.settings.count))
        times, doses = list(self._times), list(self._doses)
        if self._skip:  # the latest line fell between two kept ones: the final totals must be there
            times.append(self.last_time_s)
            doses.append(self.dose_j_per_m2.copy())
        return np.array(times), np.array(doses)

    def _bad(self, line: bytes, n_numbers: int | None) -> int:
        self.lines_bad += 1
        self.last_bad_line = line.strip()[:60].decode("ascii", errors="replace")
        if n_numbers is not None:
            self.bad_field_counts[n_numbers] += 1
        return 0

    def _line(self, line: bytes, time_s: float) -> int:
        if not line.strip():
            return 0  # blank lines (the CR of a CR LF) carry nothing
        numbers = parse_numbers(line)
        if numbers is None:
            return self._bad(line, None)
        if len(numbers) != self.settings.count:
            return self._bad(line, len(numbers))
        values = np.array(numbers) * self.settings.to_si
        if self.settings.mode == "dose":
            if not self._accept_dose(values):
                return self._bad(line, None)
        else:
            self._accept_irradiance(values, time_s)
        self.lines_ok += 1
        self.last_time_s = time_s
        self._record(time_s)
        return 1

    def _accept_dose(self, v: FloatArray) -> bool:
        prev, s = self._prev, self.settings
        tol = s.decrease_tol_j_per_m2
        if prev is None or np.all(v >= prev - tol):
            self._pending.clear()  # a dip that the stream came back from: those lines stay bad
            self._take(v)
            return True
        if self._pending and not np.all(v >= self._pending[-1] - tol):
            self._pending.clear()
        self._pending.append(v)
        board_wide = self._is_reset(prev, self._pending[0])
        if len(self._pending) < (2 if board_wide else s.resync_lines):
            return False
        self._resolve(board_wide, counted_bad=len(self._pending) - 1)
        return True

    def _is_reset(self, prev: FloatArray, v: FloatArray) -> bool:
        """All-round drop: most lit sensors fell and the sum fell below ``reset_fraction`` of before."""
        tol = self.settings.decrease_tol_j_per_m2
        fell = int(np.sum(v < prev - tol))
        lit = int(np.sum(prev > tol))
        return fell >= max(1.0, 0.5 * lit) and v.sum() <= self.settings.reset_fraction * prev.sum()

    def _resolve(self, board_wide: bool, *, counted_bad: int) -> None:
        """Accept the pending run of lines: a board reset (keep the totals) or a resync (drop the last line)."""
        assert self._prev is not None
        self.lines_bad -= counted_bad  # the pending lines counted bad so far were good after all
        self.lines_ok += counted_bad
        if board_wide:
            self.resets += 1
            self._offset = self._offset + self._prev
            self._window.clear()
        else:
            self.resyncs += 1
        v = self._pending[-1]
        self._pending.clear()
        self._take(v)

    def _take(self, v: FloatArray) -> None:
        self._prev = v
        self.dose_j_per_m2 = self._offset + v

    def settle(self) -> None:
        """At the end of a stream, accept a board reset seen on too few lines to be confirmed yet."""
        if self._pending and self._prev is not None and self._is_reset(self._prev, self._pending[0]):
            self._resolve(True, counted_bad=len(self._pending))
            self._record(self.last_time_s)

    def _accept_irradiance(self, e: FloatArray, time_s: float) -> None:
        s = self.settings
        if self._prev is not None:
            if s.sample_period_s is not None:
                self.dose_j_per_m2 = self.dose_j_per_m2 + e * s.sample_period_s  # as the firmware does
            elif self._prev_t is not None:
                dt = time_s - self._prev_t
                if 0 <= dt <= s.max_gap_s:
                    self.dose_j_per_m2 = self.dose_j_per_m2 + 0.5 * (self._prev + e) * dt
                else:
                    self.gaps += 1
        elif s.sample_period_s is not None:
            self.dose_j_per_m2 = self.dose_j_per_m2 + e * s.sample_period_s
        self._prev = e
        self._prev_t = time_s
        self.irradiance_w_per_m2 = e

    def _record(self, time_s: float) -> None:
        s = self.settings
        t = self.lines_ok * s.sample_period_s if s.sample_period_s is not None else time_s
        if s.mode == "dose":
            w = self._window
            w.append((t, self.dose_j_per_m2.copy()))
            while len(w) > 2 and w[1][0] <= t - s.irradiance_window_s:
                w.popleft()
            if len(w) >= 2 and w[-1][0] > w[0][0]:
                self.irradiance_w_per_m2 = (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])
        self._skip += 1
        if self._skip < self._stride:
            return
        self._skip = 0
        self._times.append(time_s)
        self._doses.append(self.dose_j_per_m2.copy())
        if len(self._times) > s.max_history:
            self._times = self._times[::2]
            self._doses = self._doses[::2]
            self._stride *= 2
