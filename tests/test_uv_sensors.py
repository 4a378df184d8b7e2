"""Tests for the UV sensor stream decoder and the pyserial reader (pty, loop://, socket://)."""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest
import serial
import serial.rfc2217
from hypothesis import given, settings
from hypothesis import strategies as st

from app.exceptions import InputError, SensorStreamError
from app.sensors.recordings import SensorReplay, format_board_line
from app.sensors.serial_reader import SensorArrayReader, reference_power_factor
from app.sensors.stream import SensorStreamDecoder, StreamSettings


def _ramp(n_lines: int, count: int = 15, step: float = 0.07) -> np.ndarray:
    """Cumulative doses rising by ``step`` × (sensor index + 1) per line, rounded like the board."""
    k = np.arange(n_lines)[:, None] * step * (np.arange(count) + 1)[None, :]
    return np.round(k, 2)


def _stream(rows: np.ndarray) -> bytes:
    return b"".join(format_board_line(r) for r in rows)


def _decoder(**kw: object) -> SensorStreamDecoder:
    return SensorStreamDecoder(StreamSettings(**kw))  # type: ignore[arg-type]


def test_whole_stream_gives_last_line() -> None:
    """Feeding a clean stream yields totals equal to its last line and one good line per line."""
    rows = _ramp(200)
    d = _decoder()
    d.feed(_stream(rows), 0.0)
    assert d.lines_ok == 200
    assert d.lines_bad == 0
    np.testing.assert_allclose(d.dose_j_per_m2, rows[-1], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(cuts=st.lists(st.integers(min_value=1, max_value=40), min_size=1, max_size=400))
def test_partial_lines_any_split(cuts: list[int]) -> None:
    """Any split of the byte stream into chunks gives the same totals and counts as whole lines."""
    data = _stream(_ramp(60))
    d = _decoder()
    i = 0
    for c in cuts:
        d.feed(data[i : i + c], 0.0)
        i += c
    d.feed(data[i:], 0.0)
    assert (d.lines_ok, d.lines_bad) == (60, 0)
    np.testing.assert_allclose(d.dose_j_per_m2, _ramp(60)[-1], atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(junk=st.binary(min_size=0, max_size=300))
def test_garbage_is_counted_never_fatal(junk: bytes) -> None:
    """Arbitrary bytes between good lines never raise and never change the totals of the good lines."""
    rows = _ramp(20)
    d = _decoder()
    d.feed(_stream(rows[:10]), 0.0)
    d.feed(b"\n" + junk.replace(b"\n", b"") + b"\n", 0.0)
    d.feed(_stream(rows[10:]), 0.0)
    assert d.lines_ok in (20, 21)  # the junk line may by chance be 15 valid numbers
    np.testing.assert_allclose(d.dose_j_per_m2, rows[-1], atol=1e-9)


def test_line_endings() -> None:
    """LF-only, CR-only and CR LF streams all give the same lines and totals."""
    rows = _ramp(20)
    crlf = _stream(rows)
    for data in (crlf, crlf.replace(b"\r\n", b"\n"), crlf.replace(b"\r\n", b"\r")):
        d = _decoder()
        d.feed(data + b"\n", 0.0)
        assert (d.lines_ok, d.lines_bad) == (20, 0)
        np.testing.assert_allclose(d.dose_j_per_m2, rows[-1], atol=1e-9)


def test_garbage_lines_counted() -> None:
    """Three garbage lines (text, binary, too few values) are three bad lines; the good ones all count."""
    rows = _ramp(10)
    d = _decoder()
    d.feed(_stream(rows[:5]) + b"hello board\r\n\xff\xfe\x00\r\n1.0, 2.0\r\n" + _stream(rows[5:]), 0.0)
    assert (d.lines_ok, d.lines_bad) == (10, 3)
    assert d.bad_field_counts[2] == 1


def test_board_reset_keeps_totals() -> None:
    """A reset (doses back to ~0) keeps the totals from before and adds the new counts on."""
    a, b = _ramp(100), _ramp(50)
    d = _decoder()
    d.feed(_stream(a) + _stream(b), 0.0)
    assert d.resets == 1
    np.testing.assert_allclose(d.dose_j_per_m2, a[-1] + b[-1], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    lengths=st.lists(st.integers(3, 60), min_size=1, max_size=4),
    seed=st.integers(0, 2**31 - 1),
    chunk=st.integers(1, 300),
)
def test_resets_any_split_keep_totals(lengths: list[int], seed: int, chunk: int) -> None:
    """Runs separated by board resets, split anyhow: the total is the sum of each run's last line."""
    rng = np.random.default_rng(seed)
    runs = [np.round(np.cumsum(rng.uniform(0.05, 4.0, (n, 15)), axis=0), 2) for n in lengths]
    for r in runs:
        r[0] = 0.0  # a board prints zeros on its first loop after a reset
    data = b"".join(_stream(r) for r in runs)
    d = _decoder()
    for i in range(0, len(data), chunk):
        d.feed(data[i : i + chunk], 0.0)
    d.settle()
    assert d.resets == len(runs) - 1
    assert d.lines_bad == 0
    np.testing.assert_allclose(d.dose_j_per_m2, sum(r[-1] for r in runs), atol=1e-9)


def test_corrupt_line_ignored() -> None:
    """A line with a dropped digit (one sensor decreases) is bad and does not disturb the totals."""
    rows = _ramp(30)
    text = _stream(rows[:20]).decode()
    bad = ", ".join(f"{x:.2f}" for x in rows[20]).replace(f"{rows[20][5]:.2f}", f"{rows[20][5]:.2f}"[1:], 1)
    d = _decoder()
    d.feed((text + bad + "\r\n").encode() + _stream(rows[21:]), 0.0)
    assert (d.lines_ok, d.lines_bad, d.resets) == (29, 1, 0)
    np.testing.assert_allclose(d.dose_j_per_m2, rows[-1], atol=1e-9)


def test_upward_spike_resynced() -> None:
    """An accepted line with one sensor spiking up is overruled by the consistent lines that follow."""
    rows = _ramp(30)
    spiked = rows[10].copy()
    spiked[3] += 500.0
    d = _decoder()
    d.feed(_stream(rows[:10]) + format_board_line(spiked) + _stream(rows[11:]), 0.0)
    assert d.resyncs == 1
    assert d.resets == 0
    np.testing.assert_allclose(d.dose_j_per_m2, rows[-1], atol=1e-9)


def test_count_mismatch_named() -> None:
    """A stream of 16 values per line read with count 15 is reported as a count mismatch naming both."""
    with SensorReplay([(0.0, _stream(_ramp(30, count=16)))], speed=1.0) as rep:
        reader = SensorArrayReader(rep.device_path, count=15).start()
        rep.start()
        assert reader.wait_for_lines(30, 15.0)
        reader.stop()
    with pytest.raises(SensorStreamError, match=r"16 values per line but --count is 15"):
        reader.snapshot().raise_if_unusable()


def test_irradiance_mode_integrates_host_time() -> None:
    """Irradiance mode: 1 mW/cm² for 1000 lines 15 ms apart integrates to 10 W/m² × 14.985 s (trapezoid)."""
    d = _decoder(mode="irradiance")
    line = format_board_line(np.full(15, 1.0))
    for k in range(1000):
        d.feed(line, k * 0.015)
    np.testing.assert_allclose(d.dose_j_per_m2, 10.0 * 999 * 0.015, rtol=1e-12)
    np.testing.assert_allclose(d.irradiance_w_per_m2, 10.0)


def test_irradiance_mode_fixed_period_and_gap() -> None:
    """A fixed loop period adds E·T per line; with host times a long silence is not integrated across."""
    fixed = _decoder(mode="irradiance", unit="W/m2", sample_period_s=0.02)
    for _ in range(50):
        fixed.feed(format_board_line(np.full(15, 4.0)), 0.0)
    np.testing.assert_allclose(fixed.dose_j_per_m2, 4.0 * 0.02 * 50, rtol=1e-12)
    host = _decoder(mode="irradiance", unit="W/m2", max_gap_s=0.5)
    for t in (0.0, 0.1, 0.2, 5.0, 5.1):
        host.feed(format_board_line(np.full(15, 2.0)), t)
    assert host.gaps == 1
    np.testing.assert_allclose(host.dose_j_per_m2, 2.0 * 0.3, rtol=1e-12)


def test_settings_reject_bad_values() -> None:
    """Unknown mode, unit and a zero count raise InputError naming the value and the options."""
    with pytest.raises(InputError, match=r"'power'.*\['dose', 'irradiance'\]"):
        StreamSettings(mode="power")
    with pytest.raises(InputError, match=r"'W/m2' is not allowed in dose mode"):
        StreamSettings(unit="W/m2")
    with pytest.raises(InputError, match=r"count 0"):
        StreamSettings(count=0)


def test_no_such_port_is_clear() -> None:
    """Opening a missing device raises SensorStreamError naming the port and the allowed forms."""
    with pytest.raises(SensorStreamError, match=r"/dev/does-not-exist.*socket://"):
        SensorArrayReader("/dev/does-not-exist").start()


def test_loop_url_opens_and_reports_silence() -> None:
    """A loop:// port opens (any pyserial URL works) and a silent stream is reported as 'no data'."""
    reader = SensorArrayReader("loop://").start()
    time.sleep(0.1)
    snap = reader.snapshot()
    reader.stop()
    assert snap.connected
    assert snap.lines_ok == 0
    with pytest.raises(SensorStreamError, match=r"no data from 'loop://'"):
        snap.raise_if_unusable()


class _TcpBoard:
    """A board on TCP: serves one client the given bytes, then hangs up and closes the listener."""

    def __init__(self, port: int = 0) -> None:
        self.server = socket.create_server(("127.0.0.1", port))  # SO_REUSEADDR: restart on the same port
        self.port = self.server.getsockname()[1]
        self.sent = threading.Event()
        self.hang_up = threading.Event()

    def serve(self, data: bytes) -> threading.Thread:
        def run() -> None:
            self.server.settimeout(5.0)
            conn, _ = self.server.accept()
            time.sleep(0.1)  # pyserial's open drains what arrives meanwhile, as a board's stream would be
            conn.sendall(data)
            self.sent.set()
            self.hang_up.wait(5.0)
            conn.close()
            self.server.close()

        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th


def test_socket_disconnect_reconnect_keeps_totals() -> None:
    """After the board's TCP link drops and returns with a reset board, totals are A + B and both are reported."""
    a, b = _ramp(80), _ramp(40)
    first = _TcpBoard()
    first.serve(_stream(a))
    reader = SensorArrayReader(f"socket://127.0.0.1:{first.port}", backoff_initial_s=0.02, backoff_max_s=0.1)
    reader.start()
    try:
        assert reader.wait_for_lines(80, 15.0), reader.snapshot()
        first.hang_up.set()
        assert reader.wait_until(lambda s: s.disconnects >= 1 and not s.connected, 15.0)
        time.sleep(0.15)  # a few refused reconnects happen meanwhile
        second = _TcpBoard(first.port)
        second.serve(_stream(b))
        assert reader.wait_for_lines(120, 15.0)
        snap = reader.snapshot()
        second.hang_up.set()
    finally:
        reader.stop()
    assert snap.reconnects == 1
    assert snap.resets == 1
    assert snap.lines_bad == 0
    np.testing.assert_allclose(snap.dose_j_per_m2, a[-1] + b[-1], atol=1e-9)


def test_reference_power_factor_follows_sensor() -> None:
    """A reference sensor reading 2.0 of a nominal 2.5 mW/cm² gives a factor of 0.8; it holds when stale."""
    rows = np.zeros((40, 15))
    rows[:, 4] = 2.0
    chunks = [(k * 0.015, format_board_line(r)) for k, r in enumerate(rows)]
    with SensorReplay(chunks, speed=5.0) as rep:
        reader = SensorArrayReader(rep.device_path, mode="irradiance").start()
        factor = reference_power_factor(reader, 4, 25.0)
        assert factor(0.0) == 1.0  # nothing read yet: the plan's own assumption
        rep.start()
        assert reader.wait_for_lines(40, 15.0)
        assert factor(1.0) == pytest.approx(0.8, rel=1e-12)
        reader.stop()
        assert factor(2.0) == pytest.approx(0.8, rel=1e-12)
    with pytest.raises(InputError, match=r"index 15 .* 0\.\.14"):
        reference_power_factor(reader, 15, 25.0)


def test_pty_disconnect_is_reported() -> None:
    """Closing the pseudo-terminal under a reader is a disconnect (reported), not a crash."""
    rep = SensorReplay([(0.0, _stream(_ramp(5)))], speed=1.0)
    reader = SensorArrayReader(rep.device_path, backoff_initial_s=0.02, backoff_max_s=0.05).start()
    rep.start()
    assert reader.wait_for_lines(5, 15.0)
    rep.stop()
    assert reader.wait_until(lambda s: s.disconnects >= 1, 15.0)
    snap = reader.snapshot()
    reader.stop()
    assert not snap.connected
    assert snap.last_error is not None
    assert os.path.basename(rep.device_path) in snap.last_error


class _Rfc2217Board:
    """A board behind an RFC 2217 server: pyserial's PortManager answers the telnet/COM-port options."""

    def __init__(self, data: bytes) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.data = data
        self.go = threading.Event()
        self.done = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        self.server.settimeout(5.0)
        conn, _ = self.server.accept()
        lock = threading.Lock()

        class _Net:
            def write(self, b: bytes) -> None:
                with lock:
                    conn.sendall(b)

        manager = serial.rfc2217.PortManager(serial.serial_for_url("loop://"), _Net())  # pyright: ignore[reportArgumentType]

        def from_client() -> None:  # option negotiation, baud rate, purge requests
            while True:
                try:
                    b = conn.recv(1024)
                except OSError:
                    return
                if not b:
                    return
                list(manager.filter(b))

        threading.Thread(target=from_client, daemon=True).start()
        self.go.wait(5.0)
        time.sleep(0.1)  # the client's purge request right after open must not eat the first lines
        for line in self.data.splitlines(keepends=True):
            _Net().write(b"".join(manager.escape(line)))
            time.sleep(0.001)
        self.done.wait(5.0)
        conn.shutdown(socket.SHUT_RDWR)  # wakes the thread blocked in recv, so the client sees the hang-up
        conn.close()
        self.server.close()


@pytest.mark.filterwarnings("ignore:set(Daemon|Name)\\(\\) is deprecated:DeprecationWarning")  # pyserial rfc2217
def test_rfc2217_url() -> None:
    """An rfc2217:// port (a networked serial server) is read like any other: totals equal the last line."""
    rows = _ramp(50)
    board = _Rfc2217Board(_stream(rows))
    reader = SensorArrayReader(f"rfc2217://127.0.0.1:{board.port}").start()
    board.go.set()
    try:
        assert reader.wait_for_lines(50, 15.0)
        snap = reader.snapshot()
    finally:
        reader.stop()
        board.done.set()
    assert (snap.lines_ok, snap.lines_bad) == (50, 0)
    np.testing.assert_allclose(snap.dose_j_per_m2, rows[-1], atol=1e-9)
