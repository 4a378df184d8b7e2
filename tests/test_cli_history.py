"""`uvbot plan --execute` into the history, `uvbot history`, `uvbot verify`, and the simulated intrusion."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main

CORNERS = "0.5,-0.1,0.72 0.7,-0.1,0.72 0.7,0.1,0.72 0.5,0.1,0.72"


@pytest.fixture(scope="module")
def table_cloud(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scanned table top: 0.8 × 0.8 m at z = 0.72 m with 1 mm noise (as in test_cli.py)."""
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.3, -0.4], [1.1, 0.4], (60_000, 2))
    path = tmp_path_factory.mktemp("cloud") / "table.npz"
    np.savez(path, points=np.column_stack([xy, 0.72 + rng.normal(0, 0.001, len(xy))]))
    return path


def _plan(table_cloud: Path, *extra: str) -> list[str]:
    return ["plan", "--scene", str(table_cloud), "--corners", CORNERS, "--pathogen", "ebola", "--reduction", "99.9",
            "--execute", "--arming-delay", "0.1", *extra]  # fmt: skip


def test_intrusion_resumes_by_itself_passes_and_is_recorded(
    table_cloud: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--intrusion-at: lamp off, the CLI resumes once clear after the countdown, PASS; history and report say so."""
    uvbot_data_dir = tmp_path / "data"
    monkeypatch.setenv("UVBOT_DATA_DIR", str(uvbot_data_dir))
    args = _plan(table_cloud, "--surface", "ward 3, bed table 2", "--intrusion-at", "8", "--intrusion-for", "0.3")
    assert main([*args, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["verdict"] == "pass"
    events = report["job"]["events"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["arming", "start", "interruption", "arming", "resume", "end"]
    (stop,) = [e for e in events if e["kind"] == "interruption"]
    assert stop["robot_time_s"] == pytest.approx(8.0, abs=0.011)
    assert stop["data"]["lamp_off_latency_s"] < 0.1
    assert report["job"]["interruptions"] == 1
    # The report folder is in the data directory (the test's), not in /tmp/uvbot-reports or the cwd.
    folders = list((uvbot_data_dir / "reports").iterdir())
    assert len(folders) == 1
    assert {"certificate.pdf", "heatmap.png", "report.json", "SHA256SUMS"} <= {p.name for p in folders[0].iterdir()}
    assert main(["history", "--json"]) == 0
    (job,) = json.loads(capsys.readouterr().out)
    assert job["surface"] == "ward 3, bed table 2"
    assert job["verdict"] == "pass"
    assert job["decision"] is None
    assert job["report_dir"] == str(folders[0].resolve())
    assert job["lamp_on_s"] > 1.0
    assert main(["history", "--job", str(job["id"])]) == 0
    full = json.loads(capsys.readouterr().out)
    assert [e["kind"] for e in full["events"]] == kinds
    assert main(["history", "--surface", "nowhere", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == []
    assert main(["history", "--since", "2999-01-01"]) == 0
    assert "0 job(s)" in capsys.readouterr().out
    assert main(["history", "--since", "yesterday"]) == 2


def test_verify_catches_a_changed_byte(table_cloud: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`uvbot verify` passes an untouched folder and exits 1 naming the file in which one byte changed."""
    out = tmp_path / "run"
    assert main([*_plan(table_cloud), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["verify", str(out)]) == 0
    assert "OK" in capsys.readouterr().out
    data = bytearray((out / "dose_executed.npz").read_bytes())
    data[len(data) // 2] ^= 0x01
    (out / "dose_executed.npz").write_bytes(bytes(data))
    assert main(["verify", str(out)]) == 1
    said = capsys.readouterr().out
    assert "CHANGED" in said
    assert "dose_executed.npz" in said
    assert "report.json" not in said
    (out / "dose_executed.npz").unlink()
    (out / "extra.txt").write_text("x")
    assert main(["verify", str(out)]) == 1
    said = capsys.readouterr().out
    assert "MISSING" in said
    assert "EXTRA" in said
    assert main(["verify", str(tmp_path)]) == 2  # not a report folder


def test_default_report_folder_is_never_in_tmp(table_cloud: Path, tmp_path: Path) -> None:
    """Without --out, --reports or UVBOT_DATA_DIR the report goes to the user's data dir (~/.local/share/uvbot)."""
    home = tmp_path / "home"
    env = {k: v for k, v in os.environ.items() if k not in ("UVBOT_DATA_DIR", "XDG_DATA_HOME", "UVBOT_DB")}
    env["HOME"] = str(home)
    r = subprocess.run([sys.executable, "-m", "app", *_plan(table_cloud)], capture_output=True, text=True,
                       timeout=300, check=False, env=env, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("report"))
    path = Path(line.split()[-1])
    assert path.is_relative_to(home / ".local" / "share" / "uvbot" / "reports")
    assert not (tmp_path / "out").exists()
    assert (home / ".local" / "share" / "uvbot" / "history.sqlite3").is_file()
