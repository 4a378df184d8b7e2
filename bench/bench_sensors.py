"""Benchmark: UV sensor reader throughput and latency, real-run replays, simulated array against the analytic pass."""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.integrate import IntegrationWarning, quad
from scipy.interpolate import PchipInterpolator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.dose.lamp import Lamp, RadialProfile
from app.lamp_path import LampPath
from app.sensors.pty_port import PtyPort
from app.sensors.recordings import SensorReplay, format_board_line, read_sensor_csv, replay_chunks
from app.sensors.serial_reader import SensorArrayReader
from app.sensors.sim_bar import SensorQuirks, SimulatedSensorArray, default_sensor_bar

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
BOARD_LINES_PER_S = 1 / 0.015
TARGETS = {"D90": 26.5, "D999": 79.0, "Staph_aureus": 30.0, "Ecoli": 34.0}


def throughput(n_lines: int = 20000) -> dict[str, float]:
    rows = np.cumsum(np.full((n_lines, 15), 0.07), axis=0)
    rep = SensorReplay([(0.0, format_board_line(r)) for r in rows], speed=math.inf)
    reader = SensorArrayReader(rep.device_path).start()
    t0 = time.monotonic()
    rep.start()
    ok = reader.wait_for_lines(n_lines, 60.0)
    wall = time.monotonic() - t0
    reader.stop()
    rep.stop()
    return {
        "lines": n_lines,
        "lines_per_s": n_lines / wall,
        "all_read": ok,
        "x_board_rate": n_lines / wall / BOARD_LINES_PER_S,
    }


def latency(n: int = 60) -> dict[str, float]:
    port = PtyPort()
    reader = SensorArrayReader(port.device_path).start()
    lat = []
    for k in range(n):
        t = time.monotonic()
        port.write_line(format_board_line(np.full(15, 0.01 * k)), wait_s=1.0)
        reader.wait_for_lines(k + 1, 2.0)
        lat.append(time.monotonic() - t)
        time.sleep(0.015)
    reader.stop()
    port.close()
    return {"median_ms": 1e3 * float(np.median(lat)), "p95_ms": 1e3 * float(np.percentile(lat, 95))}


def replays() -> dict[str, dict[str, object]]:
    out: dict[str, dict[str, object]] = {}
    for run, target in TARGETS.items():
        path = SHARED / "seed_sensor_runs" / f"{run}.csv"
        last = np.array([float(x) for x in path.read_text().strip().splitlines()[-1].split(",")])
        rep = SensorReplay(replay_chunks(read_sensor_csv(path)), speed=50.0)
        reader = SensorArrayReader(rep.device_path).start()
        rep.start()
        reader.wait_for_lines(rep.expected_lines, 20.0)
        reader.stop()
        rep.stop()
        snap = reader.snapshot()
        err = float(np.abs(snap.dose_j_per_m2 - last).max())
        out[run] = {
            "lines_ok": snap.lines_ok,
            "max_abs_err_vs_last_line_j_per_m2": err,
            "min_dose_j_per_m2": float(snap.dose_j_per_m2.min()),
            "target_j_per_m2": target,
            "all_reach_target": bool(np.all(snap.dose_j_per_m2 >= target)),
            "pass": err <= 0.005 and bool(np.all(snap.dose_j_per_m2 >= target)),
        }
    return out


def simulated_pass() -> dict[str, object]:
    d = np.loadtxt(SHARED / "seed_lamp_profile_0.30m.csv", delimiter=",", comments="#", skiprows=3)
    r, e = d[:, 0], 10 * d[:, 1]
    lamp = Lamp(
        name="seed", profiles=(RadialProfile(height_m=0.30, radius_m=r, irradiance_w_per_m2=e),), wavelength_nm=365
    )
    bar, v, half = default_sensor_bar(), 0.4, 0.75
    theta = math.atan2(0.12, bar[-1, 0])
    u = np.array([math.cos(theta), math.sin(theta), 0.0])
    up = np.array([0, 0, 0.30])
    path = LampPath(
        times_s=np.array([0.0, 2 * half / v]),
        positions_m=np.array([up - half * u, up + half * u]),
        axes=np.array([[0.0, 0, -1]] * 2),
    )
    y = np.abs(bar[:, 0] * math.sin(theta))
    f = PchipInterpolator(r, e)
    truth = []
    for yy in y:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IntegrationWarning)
            xm = math.sqrt(max(r[-1] ** 2 - yy**2, 0))
            truth.append(2 * quad(lambda x, yy=yy: float(f(math.hypot(x, yy))), 0, xm, limit=200)[0] / v)
    truth_arr = np.array(truth)
    res: dict[str, object] = {"analytic_j_per_m2": truth_arr.round(3).tolist()}
    bound = 10.0 * 2 * np.sqrt(np.maximum(0.16**2 - y**2, 0)) / v + 0.1
    for name, quirks, seed in (
        ("ideal", SensorQuirks.ideal(), 0),
        ("real_seed0", SensorQuirks(), 0),
        ("real_seed1", SensorQuirks(), 1),
    ):
        sim = SimulatedSensorArray(
            lamp, bar, path, quirks=quirks, seed=seed, time_scale=math.inf, duration_s=path.duration_s
        )
        reader = SensorArrayReader(sim.device_path).start()
        t0 = time.monotonic()
        sim.start()
        sim.wait(60)
        reader.wait_for_lines(sim.loops, 5)
        wall = time.monotonic() - t0
        reader.stop()
        sim.stop()
        m = reader.snapshot().dose_j_per_m2
        err = np.abs(m - truth_arr)
        ok = bool(np.all(err < (0.1 + 0.005 * truth_arr if name == "ideal" else bound)))
        res[name] = {
            "measured_j_per_m2": m.round(3).tolist(),
            "max_abs_err_j_per_m2": float(err.max()),
            "max_rel_err_where_ge_15": float((err / truth_arr)[truth_arr >= 15].max()),
            "x_real_time": path.duration_s / wall,
            "pass": ok,
        }
    return res


def main() -> None:
    tp = throughput()
    lat = latency()
    out: dict[str, object] = {
        "name": "bench_sensors",
        "reader_throughput": tp,
        "reader_latency": lat,
        "targets": {"throughput_x_board_rate": 10.0, "latency_p95_ms": 60.0},
        "pass_throughput": tp["x_board_rate"] >= 10.0,
        "pass_latency": lat["p95_ms"] <= 60.0,
    }
    if SHARED.is_dir():
        out["replays"] = replays()
        out["simulated_pass"] = simulated_pass()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
