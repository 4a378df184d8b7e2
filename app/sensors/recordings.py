"""UV sensor recordings: read the board's raw stream or our CSV export, write the export, replay on a pty."""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError, SensorStreamError
from app.sensors.pty_port import PtyBoard
from app.sensors.serial_reader import SensorArrayReader
from app.sensors.stream import parse_numbers

FloatArray = npt.NDArray[np.float64]

BOARD_PERIOD_S = 0.015
"""The paper's firmware prints one line per ~15 ms loop."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorRecording:
    """A run of the sensor array: total dose of each sensor after each line."""

    dose_j_per_m2: FloatArray
    """Cumulative dose after each line, shape (K, N) [J/m²]."""
    times_s: FloatArray | None = None
    """Time of each line, shape (K,) [s]; None for a raw board stream (one line per loop period)."""
    source: str = ""
    """Where it came from (file path or port URL)."""
    lines_bad: int = 0
    """Lines of the source that were skipped (not N numbers)."""
    bad_lines: tuple[tuple[int, bytes], ...] = ()
    """The skipped lines as read, each with the number of good lines before it: a replay sends them where
    they were, so that it reports the same bad-line count as the same bytes over a port."""

    def __post_init__(self) -> None:
        """Validate and normalise the fields."""
        d = np.array(self.dose_j_per_m2, dtype=np.float64)
        if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
            raise InputError(f"a sensor recording needs doses of shape (lines, sensors); got {d.shape}")
        d.setflags(write=False)
        object.__setattr__(self, "dose_j_per_m2", d)
        if self.times_s is not None:
            t = np.array(self.times_s, dtype=np.float64).reshape(-1)
            if t.shape[0] != d.shape[0] or np.any(np.diff(t) < 0):
                raise InputError(f"recording times must be {d.shape[0]} non-decreasing values; got {t.shape[0]}")
            t.setflags(write=False)
            object.__setattr__(self, "times_s", t)

    @property
    def count(self) -> int:
        """Number of sensors."""
        return int(self.dose_j_per_m2.shape[1])

    @property
    def final_j_per_m2(self) -> FloatArray:
        """Each sensor's total at the end of the run, shape (N,) [J/m²]."""
        return self.dose_j_per_m2[-1].copy()

    def line_times_s(self, period_s: float = BOARD_PERIOD_S) -> FloatArray:
        """The recorded times, or one ``period_s`` per line from 0 for a raw stream [s]."""
        if self.times_s is not None:
            return self.times_s.copy()
        return np.arange(self.dose_j_per_m2.shape[0]) * period_s


def read_sensor_csv(path: str | Path, *, count: int | None = None) -> SensorRecording:
    """Read a recording: the board's raw stream ("56.37, 46.34, ...") or our export (time_s column first).

    Comment lines (#) and blank lines are skipped; other lines that are not N numbers are counted in
    ``lines_bad`` and skipped, as the live reader does.

    Args:
        path: The CSV file.
        count: Sensors per line; None takes the most common number of values per line.

    Raises:
        SensorStreamError: The file is missing, not text, or holds no line of sensor values.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SensorStreamError(f"cannot read sensor recording '{p}': {exc.strerror or exc}") from exc
    lines = [ln for ln in raw.splitlines() if ln.strip() and not ln.lstrip().startswith(b"#")]
    timed = bool(lines) and lines[0].split(b",")[0].strip() == b"time_s"
    if timed:
        lines = lines[1:]
    rows = [parse_numbers(ln) for ln in lines]
    width = None if count is None else count + timed
    if width is None:
        counts = collections.Counter(len(r) for r in rows if r is not None)
        if not counts:
            first = lines[0][:40].decode("ascii", errors="replace") if lines else ""
            raise SensorStreamError(
                f"'{p}' holds no line of comma-separated sensor values (first line: {first!r}); expected the board's"
                " stream ('56.37, 46.34, ...') or a uvbot export (time_s, dose_01_j_per_m2, ...)"
            )
        width = counts.most_common(1)[0][0]
    good, bad = [], []
    for ln, r in zip(lines, rows, strict=True):
        if r is not None and len(r) == width:
            good.append(r)
        else:
            bad.append((len(good), ln))
    if not good:
        raise SensorStreamError(f"'{p}' holds no line of {width - timed} sensor values (count={count})")
    a = np.array(good)
    return SensorRecording(
        dose_j_per_m2=a[:, 1:] if timed else a,
        times_s=a[:, 0] if timed else None,
        source=str(p),
        lines_bad=len(bad),
        bad_lines=tuple(bad),
    )


def write_sensor_csv(path: str | Path, recording: SensorRecording, *, comment: str | None = None) -> None:
    """Write a recording as CSV: ``time_s, dose_01_j_per_m2, ...`` (times from 0, 4 decimals).

    Raises:
        SensorStreamError: The file cannot be written.
    """
    t = recording.line_times_s()
    names = ",".join(f"dose_{i + 1:02d}_j_per_m2" for i in range(recording.count))
    head = [f"# uvbot UV sensor recording: {recording.count} sensors, source {recording.source or '?'}"]
    if comment:
        head += [f"# {c}" for c in comment.splitlines()]
    body = [
        f"{ti:.4f}," + ",".join(f"{x:.4f}" for x in row) for ti, row in zip(t, recording.dose_j_per_m2, strict=True)
    ]
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:  # written aside and renamed over: a full disk leaves the old export whole, never a file cut mid-row
        with os.fdopen(fd, "w") as f:
            f.write("\n".join([*head, f"time_s,{names}", *body]) + "\n")
            f.flush()
            os.fsync(f.fileno())
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise SensorStreamError(f"cannot write sensor CSV '{path}': {exc.strerror or exc}") from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def recording_from_reader(reader: SensorArrayReader) -> SensorRecording:
    """What a reader has read so far, as a recording (host times from its start).

    Raises:
        SensorStreamError: No good line was read yet.
    """
    times, doses = reader.history()
    if times.shape[0] == 0:
        reader.snapshot().raise_if_unusable()
    snap = reader.snapshot()
    return SensorRecording(dose_j_per_m2=doses, times_s=times, source=reader.label, lines_bad=snap.lines_bad)


def format_board_line(dose_j_per_m2: npt.ArrayLike, *, decimals: int = 2) -> bytes:
    """One line as the paper's firmware prints it: ``56.37, 46.34, ...`` and CR LF."""
    return (", ".join(f"{x:.{decimals}f}" for x in np.asarray(dose_j_per_m2).reshape(-1)) + "\r\n").encode()


def replay_chunks(recording: SensorRecording, *, period_s: float = BOARD_PERIOD_S) -> list[tuple[float, bytes]]:
    """The recording as (time [s], board line) chunks, ready for :class:`SensorReplay`."""
    t = recording.line_times_s(period_s)
    good = [(float(ti), format_board_line(row)) for ti, row in zip(t, recording.dose_j_per_m2, strict=True)]
    bad = collections.defaultdict(list)
    for at, line in recording.bad_lines:  # each skipped line where it was: just before the next good one
        bad[at].append(line.rstrip(b"\r\n") + b"\r\n")
    chunks: list[tuple[float, bytes]] = []
    for k in range(len(good) + 1):
        when = good[min(k, len(good) - 1)][0]
        chunks += [(when, line) for line in bad.get(k, ())]
        if k < len(good):
            chunks.append(good[k])
    return chunks


class SensorReplay(PtyBoard):
    """Plays byte chunks on a pseudo-terminal at their times (divided by ``speed``), like the board would.

    Open a :class:`SensorArrayReader` on ``device_path`` first, then ``start()``: lines written before
    the reader opens the port are flushed by pyserial's open, as a real board's would be.
    """

    thread_name = "uv-sensor replay"

    def __init__(self, chunks: Sequence[tuple[float, bytes]], *, speed: float = 1.0) -> None:
        """Prepare the replay (the pseudo-terminal exists from here on).

        Args:
            chunks: (time [s], bytes) in time order; bytes may hold partial lines or garbage.
            speed: Playback speed (1 = recorded pace; 20 = twenty times faster; inf = no waiting).

        Raises:
            InputError: speed ≤ 0 or no chunks.
        """
        if not speed > 0:
            raise InputError(f"replay speed {speed} is not allowed: it must be > 0 (1 = recorded pace, 20 = faster)")
        if not chunks:
            raise InputError("nothing to replay: the recording is empty")
        super().__init__()
        self._chunks = list(chunks)
        self.speed = float(speed)
        data = b"".join(c for _, c in self._chunks)
        self.expected_lines = sum(1 for ln in data.split(b"\n")[:-1] if ln.strip())
        """Non-blank newline-terminated lines in the chunks: what a reader will count (good + bad)."""

    @property
    def duration_s(self) -> float:
        """Wall time the replay takes [s]."""
        return (self._chunks[-1][0] - self._chunks[0][0]) / self.speed

    def _play(self) -> None:
        t_first = self._chunks[0][0]
        wall0 = time.monotonic()
        for t, data in self._chunks:
            if self._stop.is_set():
                return
            if math.isfinite(self.speed):
                delay = wall0 + (t - t_first) / self.speed - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
            self.port.write_line(data, wait_s=1.0)
