"""Tests for sensor recordings: the real runs replayed through a pseudo-terminal, export and re-import."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from app.exceptions import InputError, SensorStreamError
from app.sensors.recordings import (
    SensorRecording,
    SensorReplay,
    format_board_line,
    read_sensor_csv,
    recording_from_reader,
    replay_chunks,
    write_sensor_csv,
)
from app.sensors.serial_reader import SensorArrayReader

RUNS = {"D90": 26.5, "D999": 79.0, "Staph_aureus": 30.0, "Ecoli": 34.0}
"""Each real run and its target dose [J/m²] (../shared/README.md)."""
LINES = {"D90": 293, "D999": 682, "Staph_aureus": 268, "Ecoli": 273}


def _last_line(path: Path) -> np.ndarray:
    """The file's last line, parsed here independently of the app's reader."""
    last = path.read_text().strip().splitlines()[-1]
    return np.array([float(x) for x in last.split(",")])


def _replay(chunks: list[tuple[float, bytes]], speed: float = 50.0) -> tuple[SensorArrayReader, SensorReplay]:
    rep = SensorReplay(chunks, speed=speed)
    reader = SensorArrayReader(rep.device_path).start()
    rep.start()
    assert reader.wait_for_lines(rep.expected_lines, 20.0), "the reader did not get every replayed line"
    reader.stop()
    rep.stop()
    return reader, rep


@pytest.mark.parametrize("run", list(RUNS))
def test_real_run_replay_equals_last_line(shared_dir: Path, run: str) -> None:
    """Replaying a real recording through a pty at 50× gives final doses equal to its last line (±0.005)."""
    path = shared_dir / "data" / "seed_sensor_runs" / f"{run}.csv"
    rec = read_sensor_csv(path)
    assert rec.dose_j_per_m2.shape == (LINES[run], 15)
    assert rec.lines_bad == 0
    reader, _ = _replay(replay_chunks(rec))
    snap = reader.snapshot()
    assert (snap.lines_ok, snap.lines_bad, snap.resets) == (LINES[run], 0, 0)
    np.testing.assert_allclose(snap.dose_j_per_m2, _last_line(path), atol=0.005)


@pytest.mark.parametrize("run", list(RUNS))
def test_real_run_meets_target(shared_dir: Path, run: str) -> None:
    """In every real run all 15 sensors reach the run's target dose (26.5, 79, 30, 34 J/m²)."""
    rec = read_sensor_csv(shared_dir / "data" / "seed_sensor_runs" / f"{run}.csv")
    final = rec.final_j_per_m2
    assert final.shape == (15,)
    assert np.all(final >= RUNS[run]), f"{run}: min {final.min():.2f} < {RUNS[run]}"


def test_injected_faults_keep_totals(shared_dir: Path) -> None:
    """Garbage, lines torn across writes and a board reset mid-run: totals = D90 total + D999 partial total."""
    a = read_sensor_csv(shared_dir / "data" / "seed_sensor_runs" / "D90.csv")
    b = read_sensor_csv(shared_dir / "data" / "seed_sensor_runs" / "D999.csv")
    chunks = replay_chunks(a)
    t_end = chunks[-1][0]
    for k in (5, 100, 250):  # garbage lines, as a board printing a boot banner or a noisy cable gives
        t = chunks[k][0]
        chunks.insert(k, (t, b"\xff\x00garbage \x13\r\n"))
    torn = chunks[150][1]
    chunks[150:151] = [(chunks[150][0], torn[:17]), (chunks[150][0], torn[17:])]  # one line in two writes
    tail = [(t_end + 0.015 * (k + 1), c) for k, (_, c) in enumerate(replay_chunks(b)[:300])]  # board reset
    reader, _ = _replay(chunks + tail)
    snap = reader.snapshot()
    assert (snap.lines_bad, snap.resets) == (3, 1)
    assert snap.lines_ok == 293 + 300
    np.testing.assert_allclose(snap.dose_j_per_m2, a.final_j_per_m2 + b.dose_j_per_m2[299], atol=0.005)


def test_export_round_trip(tmp_path: Path) -> None:
    """A recording written as CSV and read back has the same times and doses (to the 4 decimals written)."""
    rng = np.random.default_rng(0)
    doses = np.cumsum(rng.uniform(0, 0.1, size=(50, 15)), axis=0)
    rec = SensorRecording(dose_j_per_m2=doses, times_s=np.arange(50, dtype=np.float64) * 0.0151, source="test")
    write_sensor_csv(tmp_path / "run.csv", rec, comment="required 26.5 J/m²")
    back = read_sensor_csv(tmp_path / "run.csv")
    assert back.times_s is not None
    np.testing.assert_allclose(back.times_s, rec.line_times_s(), atol=5e-5)
    np.testing.assert_allclose(back.dose_j_per_m2, doses, atol=5e-5)


def test_reader_history_exports(tmp_path: Path) -> None:
    """What a reader read exports to CSV whose last row is the reader's totals."""
    rows = np.cumsum(np.full((40, 15), 0.07), axis=0)
    reader, _ = _replay([(k * 0.015, format_board_line(r)) for k, r in enumerate(rows)])
    rec = recording_from_reader(reader)
    write_sensor_csv(tmp_path / "live.csv", rec)
    back = read_sensor_csv(tmp_path / "live.csv")
    assert back.dose_j_per_m2.shape == (40, 15)
    np.testing.assert_allclose(back.final_j_per_m2, np.round(rows[-1], 2), atol=5e-5)


def test_replay_paces_at_speed() -> None:
    """A 0.6 s recording replayed at 4× takes about 0.15 s of wall time (not less)."""
    rows = np.cumsum(np.full((41, 15), 0.05), axis=0)
    chunks = [(k * 0.015, format_board_line(r)) for k, r in enumerate(rows)]
    rep = SensorReplay(chunks, speed=4.0)
    reader = SensorArrayReader(rep.device_path).start()
    t0 = time.monotonic()
    rep.start()
    assert rep.wait(5.0)
    wall = time.monotonic() - t0
    assert reader.wait_for_lines(41, 15.0)
    reader.stop()
    rep.stop()
    assert 0.14 <= wall < 2.0


def test_bad_files_are_clear(tmp_path: Path) -> None:
    """A missing file, a garbage file and a wrong header raise SensorStreamError naming the file."""
    with pytest.raises(SensorStreamError, match=r"nope\.csv"):
        read_sensor_csv(tmp_path / "nope.csv")
    (tmp_path / "junk.csv").write_bytes(b"hello\nworld\n")
    with pytest.raises(SensorStreamError, match=r"junk\.csv"):
        read_sensor_csv(tmp_path / "junk.csv")
    (tmp_path / "hdr.csv").write_text("a,b\nc,d\n")
    with pytest.raises(SensorStreamError, match=r"hdr\.csv.*first line: 'a,b'"):
        read_sensor_csv(tmp_path / "hdr.csv")
    with pytest.raises(InputError, match=r"speed 0"):
        SensorReplay([(0.0, b"1\n")], speed=0)
