"""The uvbot command line: required dose, plan with a report, and one clear line (exit 2) for bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_dose_json(capsys: pytest.CaptureFixture[str]) -> None:
    """`uvbot dose --k 0.0867 --reduction 99.9 --json` prints D = 79.7 J/m²."""
    assert main(["dose", "--k", "0.0867", "--reduction", "99.9", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["required_dose_j_per_m2"] == pytest.approx(79.7, abs=0.05)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["dose", "--k", "0", "--reduction", "90"], "k = 0"),
        (["dose", "--k", "nan", "--reduction", "90"], "k = nan"),
        (["dose", "--k", "0.1", "--reduction", "100"], "reduction 100"),
        (["dose", "--pathogen", "Ebolaa", "--reduction", "90"], "unknown pathogen"),
        (["dose", "--k", "0.1", "--reduction", "90", "--lamp", "nolamp.csv"], "nolamp.csv"),
    ],
)
def test_bad_input_one_line_exit_2(args: list[str], match: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Bad values exit with 2 and one line that names them — no traceback."""
    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def table_cloud(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scanned table top: 0.8 x 0.8 m at z = 0.72 m with 1 mm noise, as an .npz cloud."""
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.3, -0.4], [1.1, 0.4], (60_000, 2))
    pts = np.column_stack([xy, 0.72 + rng.normal(0, 0.001, len(xy))])
    path = tmp_path_factory.mktemp("cloud") / "table.npz"
    np.savez(path, points=pts)
    return path


def test_plan_writes_a_report(table_cloud: Path, tmp_path: Path) -> None:
    """`uvbot plan` on a cloud file writes report.json with the required fields and a passing predicted verdict."""
    out = tmp_path / "run"
    r = _run(
        "plan",
        "--scene",
        str(table_cloud),
        "--corners",
        "0.5,-0.2,0.72 0.8,-0.2,0.72 0.8,0.2,0.72 0.5,0.2,0.72",
        "--k",
        "0.0867",
        "--reduction",
        "90",
        "--no-robot",
        "--out",
        str(out),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    for key in (
        "required_dose_j_per_m2",
        "reduction_percent",
        "k_m2_per_j",
        "speed_m_per_s",
        "lane_spacing_m",
        "path_length_m",
        "planned_duration_s",
        "plane_rms_m",
        "reachable_fraction",
        "predicted",
        "verdict",
    ):
        assert key in rep
    assert rep["required_dose_j_per_m2"] == pytest.approx(26.56, abs=0.01)
    assert rep["predicted"]["min_dose_j_per_m2"] >= 26.56
    assert rep["verdict"] == "pass"
    assert (out / "dose_predicted.npz").is_file()
    npz = np.load(out / "dose_predicted.npz")
    assert npz["grid_dose_j_per_m2"][npz["grid_inside"]].min() >= 26.56


@pytest.mark.parametrize(
    ("corners", "match"),
    [
        ("0.5,0,0.72 0.6,0,0.72", "at least 3 corners"),
        ("0.5,0,0.72 0.6,0,0.72 0.7,0,0.72", "collinear"),
        ("0.5,0,0.72 0.6,x,0.72 0.7,0.1,0.72", "0.6,x,0.72"),
        ("2.5,2,0.72 2.8,2,0.72 2.8,2.3,0.72", "not above any surface"),
    ],
)
def test_plan_bad_corners(table_cloud: Path, corners: str, match: str) -> None:
    """Too few, collinear, unparsable corners or corners over no surface: exit 2, one line."""
    r = _run(
        "plan",
        "--scene",
        str(table_cloud),
        "--corners",
        corners,
        "--k",
        "0.1",
        "--reduction",
        "90",
        "--no-robot",
        "--out",
        "/tmp/uvbot-never",
    )
    assert r.returncode == 2
    assert match in r.stderr
    assert "Traceback" not in r.stderr


def test_plan_bad_scene_and_transform(tmp_path: Path, table_cloud: Path) -> None:
    """An unknown cloud format and a transform that doesn't parse are refused with exit 2."""
    bad = tmp_path / "cloud.abc"
    bad.write_text("1 2 3\n")
    r = _run("plan", "--scene", str(bad), "--corners", "auto", "--k", "0.1", "--reduction", "90", "--no-robot")
    assert r.returncode == 2
    assert "cloud.abc" in r.stderr
    r = _run(
        "plan",
        "--scene",
        str(table_cloud),
        "--cloud-to-base",
        "1 2 three",
        "--corners",
        "auto",
        "--k",
        "0.1",
        "--reduction",
        "90",
        "--no-robot",
    )
    assert r.returncode == 2
    assert "1 2 three" in r.stderr


def test_warm_up(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """`uvbot warm-up` (run by the install) loads the models and compiles the kernels; a bad scene is one line."""
    assert main(["warm-up", "--scene", "none"]) == 0
    assert "warmed up in" in capsys.readouterr().out
    assert main(["warm-up", "--scene", str(tmp_path / "missing.pcd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uvbot warm-up: error:")
    assert "missing.pcd" in err
    assert len(err.strip().splitlines()) == 1


def test_fault_mid_run_writes_the_report_then_the_error(
    table_cloud: Path, tmp_path: Path, robot_fault, capsys: pytest.CaptureFixture[str]
) -> None:
    """A robot fault during `--execute` still writes the report of what was delivered, then one error line.

    The fault comes after 20 lamp-on joint-state batches: the report says stopped early, verdict fail; exit 1.
    """
    robot_fault("base driver: odometry lost")
    out = tmp_path / "run"
    corners = "0.5,-0.1,0.72 0.7,-0.1,0.72 0.7,0.1,0.72 0.5,0.1,0.72"
    args = ["plan", "--scene", str(table_cloud), "--corners", corners, "--k", "0.0867", "--reduction", "90"]
    assert main([*args, "--execute", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["uvbot plan: error: the run stopped on an error: base driver: odometry lost"]
    rep = json.loads((out / "report.json").read_text())
    assert rep["verdict"] == "fail"
    assert rep["executed"]["stopped_early"] is True
    assert any("odometry lost" in n for n in rep["executed"]["notes"])
    assert 0 < rep["executed"]["max_dose_j_per_m2"]
