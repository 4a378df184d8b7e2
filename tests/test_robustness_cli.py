"""Hostile and mistaken input to the ``uvbot`` CLI (issue 16), each run as a subprocess, table-driven.

Every case: the exit code, no traceback, the bad value named in the one error line, and done within a
few seconds (refused before any long planning).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

CORNERS = "0.5,-0.2,0.72 0.8,-0.2,0.72 0.8,0.2,0.72 0.5,0.2,0.72"
TIME_LIMIT_S = 30.0
"""Every refusal comes within this (the interpreter, numpy, Open3D and a small cloud load take ~3–8 s on
the shared 2-core machine)."""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A small table cloud in each format, cut and corrupted copies, lamp files, and places to write."""
    d = tmp_path_factory.mktemp("robust")
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.3, -0.4], [1.1, 0.4], (20_000, 2))
    pts = np.column_stack([xy, 0.72 + rng.normal(0, 0.001, len(xy))])
    np.savez(d / "table.npz", points=pts)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    out: dict[str, Path] = {"table": d / "table.npz"}
    for name, ascii_ in (("ply", False), ("pcd", True)):
        full = d / f"table.{name}"
        o3d.io.write_point_cloud(full, pc, write_ascii=ascii_)
        data = full.read_bytes()
        (d / f"half.{name}").write_bytes(data[: len(data) // 2])
        out[f"half_{name}"] = d / f"half.{name}"
    ascii_ply = d / "ascii.ply"
    o3d.io.write_point_cloud(ascii_ply, pc, write_ascii=True)
    lines = ascii_ply.read_text().splitlines()
    lines[len(lines) // 2] = "0.5 oops 0.72"
    (d / "badtoken.ply").write_text("\n".join(lines) + "\n")
    out["badtoken_ply"] = d / "badtoken.ply"
    seed = Path(__file__).resolve().parents[1] / "app" / "data" / "seed_lamp_profile_0.30m.csv"
    rows = seed.read_text().splitlines()
    (d / "lamp_mm_0.30m.csv").write_text("\n".join([*rows[:-1], "160.0,0.32"]) + "\n# wavelength_nm = 365\n")
    out["lamp_mm"] = d / "lamp_mm_0.30m.csv"
    (d / "a_file").write_text("x")
    out["a_file"] = d / "a_file"
    (d / "other").mkdir()
    (d / "other" / "notes.txt").write_text("mine")
    out["other"] = d / "other"
    return out


_DATA_HOME = tempfile.mkdtemp(prefix="uvbot-robust-")
"""The runs' data directory (job history, default report folders): never the user's."""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONWARNINGS": "ignore", "XDG_DATA_HOME": _DATA_HOME,
            "UVBOT_DB": f"sqlite:///{_DATA_HOME}/history.sqlite3"}  # fmt: skip


def _run(*args: str, timeout_s: float = 60.0) -> tuple[subprocess.CompletedProcess, float]:
    env = _env()
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
    )
    return r, time.monotonic() - t0


def _plan(*extra: str, scene: str = "{table}", corners: str = CORNERS) -> list[str]:
    return ["plan", "--scene", scene, "--corners", corners, "--k", "0.0867", "--reduction", "90", *extra]


# (id, argv with {placeholders} of the files fixture, exit code, a fragment the one error line must hold)
CASES: list[tuple[str, list[str], int, str]] = [
    # silent wrong results
    ("half PLY", _plan("--no-robot", scene="{half_ply}"), 2, "refusing a partial cloud"),
    ("half ASCII PCD", _plan("--no-robot", scene="{half_pcd}"), 2, "refusing a partial cloud"),
    ("PLY bad token", _plan("--no-robot", scene="{badtoken_ply}"), 2, "'0.5 oops 0.72'"),
    ("pathogen substring", ["dose", "--pathogen", "virus", "--reduction", "90"], 2, "'virus' is ambiguous"),
    ("pathogen one letter", ["dose", "--pathogen", "a", "--reduction", "90"], 2, "'a' is ambiguous"),
    ("pathogen staph", ["dose", "--pathogen", "staph", "--reduction", "90"], 2, "Staphylococcus epidermis"),
    ("pathogen typo", ["dose", "--pathogen", "Ebloa", "--reduction", "90"], 2, "did you mean 'Ebola Sudan"),
    ("k huge", ["dose", "--k", "1e308", "--reduction", "90", "--json"], 2, "k = 1e308 m²/J"),
    ("k denormal", ["dose", "--k", "5e-324", "--reduction", "90", "--json"], 2, "k = 5e-324 m²/J"),
    ("reduction tiny", ["dose", "--k", "0.1", "--reduction", "1e-320", "--json"], 2, "reduction 1e-320 %"),
    # refused well already (kept so)
    ("k negative", ["dose", "--k", "-0.1", "--reduction", "90"], 2, "k = -0.1"),
    ("k text", ["dose", "--k", "abc", "--reduction", "90"], 2, "'abc'"),
    ("reduction 100", ["dose", "--k", "0.1", "--reduction", "100"], 2, "reduction 100 %"),
    ("reduction nan", ["dose", "--k", "0.1", "--reduction", "nan"], 2, "reduction nan %"),
    ("corners two", _plan(corners="0,0,0 1,0,0"), 2, "2 corner(s)"),
    ("corners text", _plan(corners="a,b,c 1,0,0 0,1,0"), 2, "'a,b,c'"),
    ("corners inf", _plan(corners="0,0,inf 1,0,0 0,1,0"), 2, "'0,0,inf'"),
    ("scene missing", _plan(scene="/no/such.pcd"), 2, "no such point cloud file"),
    ("scene format", _plan(scene="{a_file}"), 2, "unknown point cloud format"),
    ("lamp missing", _plan("--lamp", "/no/lamp.csv"), 2, "'/no/lamp.csv'"),
    ("height range", _plan("--height", "5"), 2, "working height 5.0 m"),
    ("margin below 1", _plan("--margin", "0.5"), 2, "0.5"),
    ("speed rule", _plan("--speed-rule", "fast"), 2, "'fast'"),
    ("cloud-to-base text", _plan("--cloud-to-base", "1 2 x"), 2, "'1 2 x'"),
    ("cloud-to-base count", _plan("--cloud-to-base", "1 2 3"), 2, "has 3 numbers"),
    ("unknown command", ["frobnicate"], 2, "'frobnicate'"),
    ("sensors count 0", ["sensors", "--replay", "{a_file}", "--count", "0"], 2, "--count 0"),
    ("sensors duration", ["sensors", "--replay", "{a_file}", "--duration", "-1"], 2, "--duration -1"),
    ("sensors replay not a recording", ["sensors", "--replay", "{a_file}"], 2, "holds no line"),
    ("cell range", _plan("--cell", "0.0001"), 2, "cell size 0.0001 m"),
    # hangs and tracebacks
    ("base nan", _plan("--base", "nan 0 0"), 2, "--base 'nan 0 0'"),
    ("base inf", _plan("--base", "0 0 inf"), 2, "--base '0 0 inf'"),
    ("base text", _plan("--base", "1 2"), 2, "--base '1 2'"),
    ("out is a file", _plan("--out", "{a_file}"), 2, "is an existing file"),
    ("out under a file", _plan("--out", "{a_file}/run"), 2, "which is a file"),
    ("out in /proc", _plan("--out", "/proc/uvbot-run"), 2, "cannot create a folder in '/proc'"),
    ("out holds other files", _plan("--out", "{other}"), 2, "notes.txt"),
    (
        "history db cannot open",
        _plan("--execute", "--db", "sqlite:////proc/uvbot/h.db"),
        2,
        "cannot open the history database sqlite:////proc/uvbot/h.db",
    ),
    ("lamp radii in mm", _plan("--lamp", "{lamp_mm}"), 2, "last radius 160 m"),
    ("port too large", ["serve", "--port", "70000"], 2, "--port 70000"),
    ("port negative", ["serve", "--port", "-1"], 2, "--port -1"),
    ("host unknown", ["serve", "--host", "no.such.host.invalid"], 2, "'no.such.host.invalid' does not resolve"),
    ("host not ours", ["serve", "--host", "192.0.2.1"], 2, "not an address of this machine"),
    # slow failures, refused up front with the estimate
    ("height 2 cm", _plan("--height", "0.02"), 2, "lanes 0.4 cm apart"),
    ("region 5 x 5 m", _plan(corners="0,-2.5,0.72 5,-2.5,0.72 5,2.5,0.72 0,2.5,0.72"), 2, "lanes"),
    (
        "1 mm cells, 1.9 m",
        _plan("--cell", "0.001", corners="0,-1,0.72 1.9,-1,0.72 1.9,0.9,0.72 0,0.9,0.72"),
        2,
        "3,610,000 dose cells",
    ),
    # checks that need no plan, before the plan
    ("execute without robot", _plan("--execute", "--no-robot"), 2, "drop --no-robot"),
    ("sensor bar without execute", _plan("--sensor-bar"), 2, "add --execute"),
    # sensors
    ("sensors no source", ["sensors"], 2, "--port PORT or --replay"),
    ("sensors bad csv folder", ["sensors", "--replay", "{a_file}", "--csv", "/no/such/dir/x.csv"], 2, "/no/such/dir"),
]


@pytest.mark.parametrize(("argv", "code", "fragment"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_in_one_line(files: dict[str, Path], argv: list[str], code: int, fragment: str) -> None:
    """Exit code 2, one error line naming the value, no traceback, stdout empty, within a few seconds."""
    r, seconds = _run(*[a.format(**files) for a in argv])
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    assert fragment.format(**files) in r.stderr
    assert r.stdout == ""
    assert seconds < TIME_LIMIT_S


def test_dose_json_is_strict_and_common_names_work() -> None:
    """`dose --json` prints strict JSON (no Infinity/NaN); covid resolves to the SARS-CoV-2 entries."""
    r, _ = _run("dose", "--pathogen", "covid", "--reduction", "99.9", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert out["pathogen"].startswith("SARS-CoV-2 · ")
    assert out["required_dose_j_per_m2"] > 0


def test_plan_fail_verdict_exits_3_with_pure_json(files: dict[str, Path], tmp_path: Path) -> None:
    """A FAIL verdict exits 3 (documented), --json stdout is one strict JSON object, the folder holds one report."""
    out = tmp_path / "run"
    (out).mkdir()
    (out / "dose_executed.npz").write_bytes(b"stale")  # an earlier run's file, and this run plans only
    (out / "report.json").write_text("{}")
    argv = _plan("--no-robot", "--margin", "1.0", "--json", "--out", str(out), "--cell", "0.01")
    r, _ = _run(*[a.format(**files) for a in argv])
    report = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert r.returncode == (0 if report["verdict"] == "pass" else 3)
    assert not (out / "dose_executed.npz").exists()  # replaced whole: no stale executed map beside a plan
    assert not (out / ".INCOMPLETE.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no stage folder left
    mask = os.umask(0)
    os.umask(mask)
    assert (out / "report.json").stat().st_mode & 0o777 == 0o666 & ~mask


def test_port_in_use_says_where_it_serves(files: dict[str, Path]) -> None:
    """With the port taken, `serve` says so and prints the URL of the port it took instead."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--scene", str(files["table"]), "--port", str(port)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_env(),
        ) as proc:  # fmt: skip
            lines = []
            deadline = time.monotonic() + 60
            assert proc.stdout is not None
            try:
                while time.monotonic() < deadline:
                    line = proc.stdout.readline()
                    lines.append(line)
                    if "in a browser" in line or not line:
                        break
            finally:
                proc.terminate()
                proc.wait(timeout=20)
    text = "".join(lines)
    assert f"port {port} is in use; serving on port" in text
    moved = int(text.split("serving on port ")[1].split()[0])
    assert f"http://127.0.0.1:{moved} " in text


def _raw_stream(path: Path, lines: int, bad_every: int) -> int:
    """A board stream of cumulative doses with a garbage line every ``bad_every`` lines; returns the bad count."""
    rng = np.random.default_rng(1)
    dose, rows, bad = np.zeros(15), [], 0
    for i in range(lines):
        dose += rng.uniform(0, 1, 15)
        if i % bad_every == 3:
            rows.append("garbage ###")
            bad += 1
        else:
            rows.append(", ".join(f"{x:.2f}" for x in dose))
    path.write_text("\n".join(rows) + "\n")
    return bad


def test_replay_counts_the_files_bad_lines(tmp_path: Path) -> None:
    """`sensors --replay` reports as many bad lines as the file holds (it reported 1 for 8)."""
    path = tmp_path / "raw.csv"
    bad = _raw_stream(path, 60, 7)
    r, _ = _run("sensors", "--replay", str(path), "--speed", "50", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["lines_bad"] == bad == 9


def test_sensors_sigterm_prints_the_result_and_writes_the_csv_whole(tmp_path: Path) -> None:
    """SIGTERM mid-read stops like Ctrl-C: the dose table is printed and the CSV written whole (renamed over)."""
    path = tmp_path / "raw.csv"
    _raw_stream(path, 2000, 50)
    out_csv = tmp_path / "run.csv"
    out_csv.write_text("the previous export\n")
    with subprocess.Popen(
        [sys.executable, "-m", "app.cli", "sensors", "--replay", str(path), "--csv", str(out_csv)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    ) as proc:  # fmt: skip
        time.sleep(8.0)  # the replay runs at the board's pace: 2000 lines take 30 s
        proc.terminate()
        stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert "lines ok" in stdout
    assert f"exported {out_csv}" in stdout
    text = out_csv.read_text()
    assert text.startswith("# uvbot UV sensor recording")
    assert text.endswith("\n")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.csv.")]  # no temporary file left


def test_library_writes_to_stdout_do_not_break_json() -> None:
    """What a C library prints on descriptor 1 (Open3D's coloured warnings) goes to stderr; stdout stays JSON."""
    code = (
        "import os, sys\n"
        "import app.cli as cli\n"
        "real = cli._cmd_dose\n"
        "def noisy(args):\n"
        "    os.write(1, b'\\x1b[1;33m[Open3D WARNING] Read PLY failed\\x1b[0;m\\n')\n"
        "    return real(args)\n"
        "cli._cmd_dose = noisy\n"
        "sys.exit(cli.main(['dose', '--k', '0.1', '--reduction', '90', '--json']))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60, env=_env(),
        cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["required_dose_j_per_m2"] == pytest.approx(23.0259, abs=1e-3)
    assert "Open3D WARNING" in r.stderr
