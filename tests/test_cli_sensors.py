"""Tests for `uvbot sensors`: replayed real runs, JSON and CSV output, and clear exit-2 errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.sensors.cli import main
from app.sensors.recordings import format_board_line, read_sensor_csv
from tests.test_uv_sensors import _TcpBoard

ROOT = Path(__file__).resolve().parents[1]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["sensors", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def _last_line(path: Path) -> list[float]:
    return [float(x) for x in path.read_text().strip().splitlines()[-1].split(",")]


def test_replay_json_equals_last_line(shared_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--replay D999.csv --speed 50 --json` reports the file's last line and passes 79 J/m² (exit 0)."""
    path = shared_dir / "data" / "seed_sensor_runs" / "D999.csv"
    code, out, _ = _run(capsys, "--replay", str(path), "--speed", "50", "--required", "79", "--json")
    res = json.loads(out)
    assert code == 0
    assert res["passed"] is True
    assert res["below_required"] == []
    assert res["lines_ok"] == 682
    np.testing.assert_allclose(res["dose_j_per_m2"], _last_line(path), atol=0.005)


def test_replay_table_fail_and_csv(shared_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Against 40 J/m² the D90 table marks exactly the sensors below 40 as FAIL, exits 3, and exports the run."""
    path = shared_dir / "data" / "seed_sensor_runs" / "D90.csv"
    out_csv = tmp_path / "run.csv"
    code, out, _ = _run(capsys, "--replay", str(path), "--speed", "50", "--required", "40", "--csv", str(out_csv))
    last = _last_line(path)
    assert code == 3
    assert out.count("FAIL") == sum(d < 40 for d in last) + 1  # one per sensor, one in the summary
    assert f"{max(last):9.2f}  pass" in out
    rec = read_sensor_csv(out_csv)
    assert rec.dose_j_per_m2.shape == (293, 15)
    np.testing.assert_allclose(rec.final_j_per_m2, last, atol=5e-5)


def test_no_such_port_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """A missing port gives exit 2 and one line naming the port and the allowed port forms."""
    code, out, err = _run(capsys, "--port", "/dev/ttyNOPE")
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1
    assert "'/dev/ttyNOPE'" in err
    assert "socket://HOST:PORT" in err


def test_garbage_only_stream_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """A stream of nothing but garbage (a wrong baud rate) exits 2 with one line suggesting --baud."""
    board = _TcpBoard()
    board.serve(b"\x8f\x03garbage at the wrong baud\r\n" * 40)
    code, _, err = _run(capsys, "--port", f"socket://127.0.0.1:{board.port}", "--duration", "0.4")
    board.hang_up.set()
    assert code == 2
    assert err.count("\n") == 1
    assert "none was 15 comma-separated numbers" in err
    assert "--baud" in err


def test_count_mismatch_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """A 15-sensor stream read with --count 14 exits 2 naming both counts and the value to use."""
    board = _TcpBoard()
    board.serve(b"".join(format_board_line(np.full(15, 0.1 * k)) for k in range(30)))
    code, _, err = _run(capsys, "--port", f"socket://127.0.0.1:{board.port}", "--count", "14", "--duration", "0.4")
    board.hang_up.set()
    assert code == 2
    assert "15 values per line but --count is 14" in err
    assert "--count 15" in err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--replay", "nope.csv"], "nope.csv"),
        (["--port", "loop://", "--replay", "x.csv"], "exactly one of --port"),
        (["--port", "loop://", "--duration", "-1"], "--duration -1"),
        (["--port", "loop://", "--required", "0"], "--required 0"),
        (["--port", "loop://", "--count", "0"], "--count 0"),
        (["--port", "loop://", "--speed", "0"], "--speed 0"),
        (["--port", "loop://", "--csv", "/no/such/dir/x.csv"], "/no/such/dir"),
    ],
)
def test_bad_arguments_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> None:
    """Each bad argument gives exit 2 and one error line that names the bad value."""
    code, _, err = _run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1
    assert needle in err


def test_module_entry_no_traceback() -> None:
    """`python -m app.sensors.cli` with a bad port exits 2 without a traceback."""
    proc = subprocess.run(
        [sys.executable, "-m", "app.sensors.cli", "sensors", "--port", "socket://127.0.0.1:1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith("uvbot sensors: error: cannot open sensor port 'socket://127.0.0.1:1'")
