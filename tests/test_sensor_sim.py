"""Tests for the simulated UV sensor array: geometry, quirks, and agreement with the analytic dose of a pass."""

from __future__ import annotations

import functools
import math
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import IntegrationWarning, quad
from scipy.interpolate import PchipInterpolator

from app.dose.lamp import Lamp, RadialProfile
from app.exceptions import InputError
from app.lamp_path import LampPath
from app.sensors.lamp_state import LampPoseFeed
from app.sensors.serial_reader import SensorArrayReader, reference_power_factor
from app.sensors.sim_bar import (
    SensorCalibration,
    SensorQuirks,
    SimulatedSensorArray,
    default_sensor_bar,
    sensor_readings_w_per_m2,
)

HEIGHT_M = 0.30
SPEED_M_PER_S = 0.4


def _profile(shared_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    d = np.loadtxt(shared_dir / "data" / "seed_lamp_profile_0.30m.csv", delimiter=",", comments="#", skiprows=3)
    return d[:, 0], 10.0 * d[:, 1]  # mW/cm² → W/m²


def _seed_lamp(shared_dir: Path) -> Lamp:
    r, e = _profile(shared_dir)
    profile = RadialProfile(height_m=HEIGHT_M, radius_m=r, irradiance_w_per_m2=e)
    return Lamp(name="seed-flashlight", profiles=(profile,), wavelength_nm=365)


def _read_through_pty(sim: SimulatedSensorArray) -> np.ndarray:
    reader = SensorArrayReader(sim.device_path, count=sim.count).start()
    sim.start()
    assert sim.wait(60.0)
    assert reader.wait_for_lines(sim.loops, 15.0)
    snap = reader.snapshot()
    reader.stop()
    sim.stop()
    assert snap.lines_bad == 0
    assert snap.lines_ok == sim.loops
    return snap.dose_j_per_m2


def test_default_bar_geometry() -> None:
    """15 sensors on a 1 m bar: pitch 1/15 m, centred, along the given direction, half a pitch to each end."""
    bar = default_sensor_bar((1.0, 2.0, 0.72), (0.0, 2.0, 0.0))
    assert bar.shape == (15, 3)
    np.testing.assert_allclose(np.diff(bar[:, 1]), 1.0 / 15, rtol=1e-12)
    np.testing.assert_allclose(bar.mean(axis=0), [1.0, 2.0, 0.72], atol=1e-12)
    assert bar[-1, 1] - bar[0, 1] == pytest.approx(14 / 15, rel=1e-12)
    with pytest.raises(InputError, match="direction"):
        default_sensor_bar(direction=(0, 0, 0))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), e=st.floats(0.0, 280.0))
def test_readings_within_tolerance(seed: int, e: float) -> None:
    """Every reading is within ±1 mW/cm² (10 W/m²) of the truth up to the seed lamp's peak, for any calibration."""
    q = SensorQuirks()
    cal = SensorCalibration.draw(15, q, seed)
    r = sensor_readings_w_per_m2(np.full(15, e), cal, q)
    assert np.all(np.abs(r - e) <= 10.0 + 1e-9)


def test_dark_gate_and_saturation() -> None:
    """A dark sensor reads exactly 0 despite its offset; 3 W/m² is gated to 0; 2000 W/m² reads full scale 400."""
    q = SensorQuirks()
    cal = SensorCalibration(gain=np.full(3, 1.02), offset_w_per_m2=np.full(3, 2.9))
    r = sensor_readings_w_per_m2(np.array([0.0, 0.9, 2000.0]), cal, q)
    np.testing.assert_allclose(r, [0.0, 0.0, 400.0], atol=1e-9)
    with pytest.raises(InputError, match="exceeds the tolerance"):
        SensorQuirks(gain_error_max=0.05)


def _diagonal_pass() -> tuple[LampPath, np.ndarray, np.ndarray]:
    """A straight pass 0.30 m above the bar at 0.4 m/s, angled so cross-track offsets span 0–0.12 m."""
    bar = default_sensor_bar()
    theta = math.atan2(0.12, bar[-1, 0])
    u = np.array([math.cos(theta), math.sin(theta), 0.0])
    half = 0.75  # the pass runs past the footprint (0.16 m) of the end sensors
    up = np.array([0.0, 0.0, HEIGHT_M])
    path = LampPath(
        times_s=np.array([0.0, 2 * half / SPEED_M_PER_S]),
        positions_m=np.array([up - half * u, up + half * u]),
        axes=np.array([[0.0, 0, -1], [0, 0, -1]]),
    )
    y = np.abs(bar[:, 0] * math.sin(theta))
    return path, bar, y


def _analytic_dose(shared_dir: Path, y_m: np.ndarray) -> np.ndarray:
    """D(y) = (1/v) ∫ E(√(x² + y²)) dx with the measured profile (PCHIP), by scipy quad."""
    return np.array(_analytic_cached(shared_dir, tuple(float(y) for y in y_m)))


@functools.cache
def _analytic_cached(shared_dir: Path, y_m: tuple[float, ...]) -> tuple[float, ...]:
    r, e = _profile(shared_dir)
    f = PchipInterpolator(r, e)

    def e_at(x: float, y: float) -> float:
        rr = math.hypot(x, y)
        return float(f(rr)) if rr <= r[-1] else 0.0

    out = []
    for y in y_m:
        x_max = math.sqrt(max(r[-1] ** 2 - y**2, 0.0))
        knots = [math.sqrt(k**2 - y**2) for k in r if k > y]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IntegrationWarning)
            val = 2 * quad(e_at, 0.0, x_max, args=(y,), points=knots[:-1] or None, limit=200)[0]
        out.append(val / SPEED_M_PER_S)
    return tuple(out)


def test_ideal_sensors_match_analytic_pass(shared_dir: Path) -> None:
    """Ideal sensors read through the pty match the analytic pass dose within 0.1 J/m² + 0.5 %.

    0.1 J/m² bounds the firmware's 15 ms rectangle rule at the profile's edge (a 3.2 W/m² step at
    r = 0.16 m, once on each side) plus the 0.005 print rounding.
    """
    path, bar, y = _diagonal_pass()
    truth = _analytic_dose(shared_dir, y)
    lamp = _seed_lamp(shared_dir)
    sim = SimulatedSensorArray(
        lamp, bar, path, quirks=SensorQuirks.ideal(), time_scale=math.inf, duration_s=path.duration_s
    )
    measured = _read_through_pty(sim)
    assert truth.max() == pytest.approx(41.0, abs=0.5)  # the centre sensor, right under the pass
    np.testing.assert_array_less(np.abs(measured - truth), 0.1 + 0.005 * truth)


def test_real_sensors_within_tolerance_of_analytic_pass(shared_dir: Path) -> None:
    """With the sensors' quirks each dose is within the ±1 mW/cm² tolerance times the time under the footprint."""
    path, bar, y = _diagonal_pass()
    truth = _analytic_dose(shared_dir, y)
    r_max = 0.16
    t_footprint = 2 * np.sqrt(np.maximum(r_max**2 - y**2, 0.0)) / SPEED_M_PER_S
    bound = 10.0 * t_footprint + 0.1
    for seed in (0, 1, 2):
        lamp = _seed_lamp(shared_dir)
        sim = SimulatedSensorArray(lamp, bar, path, seed=seed, time_scale=math.inf, duration_s=path.duration_s)
        measured = _read_through_pty(sim)
        np.testing.assert_array_less(np.abs(measured - truth), bound)


def test_saturated_static_lamp(shared_dir: Path) -> None:
    """A lamp 0.15 m above a sensor (4 × 270 W/m²) reads full scale: 400 W/m² × 1.5 s = 600 J/m²."""
    lamp = _seed_lamp(shared_dir)
    pos = np.array([[0.0, 0.0, 0.0]])

    def state(t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        return np.array([0.0, 0.0, 0.15]), np.array([0.0, 0.0, -1.0]), True

    sim = SimulatedSensorArray(lamp, pos, state, time_scale=math.inf, duration_s=1.5)
    assert sim.true_irradiance_w_per_m2(0.0)[0] == pytest.approx(4 * 269.6, rel=1e-3)
    np.testing.assert_allclose(_read_through_pty(sim), [600.0], atol=0.01)


def test_real_time_pace_and_dark_room(shared_dir: Path) -> None:
    """At real-time pace the loop prints about one line per 15 ms, and with the lamp off every dose stays 0."""

    def off(t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        return np.zeros(3), np.array([0.0, 0.0, -1.0]), False

    sim = SimulatedSensorArray(_seed_lamp(shared_dir), default_sensor_bar(), off, duration_s=0.3)
    t0 = time.monotonic()
    measured = _read_through_pty(sim)
    assert 0.28 <= time.monotonic() - t0 < 3.0  # a lower bound that matters; the upper one is for a loaded machine
    assert sim.loops == 21
    np.testing.assert_array_equal(measured, 0.0)


def test_irradiance_stream_integrated_by_host(shared_dir: Path) -> None:
    """An array printing irradiance (mW/cm²), integrated by the reader at the 15 ms loop, gives the analytic pass dose.

    Bound: the ideal-sensor bound plus the print rounding (±0.005 mW/cm² × 15 ms per line, ≤ 0.02 J/m² here).
    """
    path, bar, y = _diagonal_pass()
    truth = _analytic_dose(shared_dir, y)
    lamp = _seed_lamp(shared_dir)
    sim = SimulatedSensorArray(
        lamp,
        bar,
        path,
        quirks=SensorQuirks.ideal(),
        time_scale=math.inf,
        duration_s=path.duration_s,
        output="irradiance",
    )
    reader = SensorArrayReader(sim.device_path, mode="irradiance", sample_period_s=0.015).start()
    sim.start()
    assert sim.wait(60.0)
    assert reader.wait_for_lines(sim.loops, 15.0)
    reader.stop()
    sim.stop()
    measured = reader.snapshot().dose_j_per_m2
    np.testing.assert_array_less(np.abs(measured - truth), 0.12 + 0.005 * truth)


def test_reference_sensor_tracks_lamp_decay(shared_dir: Path) -> None:
    """A reference sensor under the fading seed lamp gives a power factor equal to the measured 30-minute decay.

    Truth: the battery column of ../shared/data/seed_lamp_discharge.csv, read here (11.19 / 17.05 at 1800 s).
    Tolerance 1 %: the sensor's fixed offset (≤ 3 W/m²) and ADC step barely move a ratio of ~270 W/m² readings.
    """
    rows = np.loadtxt(shared_dir / "data" / "seed_lamp_discharge.csv", delimiter=",", comments="#", skiprows=3)
    t_s, battery = rows[:, 0], rows[:, 2]
    lamp = Lamp(
        name="seed-flashlight",
        profiles=_seed_lamp(shared_dir).profiles,
        wavelength_nm=365,
        decay_time_s=t_s,
        decay_factor=battery / battery[0],
    )

    def above(t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        return np.array([0.0, 0.0, HEIGHT_M]), np.array([0.0, 0.0, -1.0]), True

    # One loop per simulated second: 30 minutes in a fraction of a second of wall time.
    sim = SimulatedSensorArray(
        lamp,
        np.zeros((1, 3)),
        above,
        apply_decay=True,
        loop_period_s=1.0,
        time_scale=math.inf,
        duration_s=1800.0,
        output="irradiance",
    )
    reader = SensorArrayReader(sim.device_path, count=1, mode="irradiance", sample_period_s=1.0).start()
    nominal = float(sensor_readings_w_per_m2(sim.true_irradiance_w_per_m2(0.0), sim.calibration, sim.quirks)[0])
    factor = reference_power_factor(reader, 0, nominal)
    sim.start()
    assert sim.wait(60.0)
    assert reader.wait_for_lines(sim.loops, 15.0)
    measured = factor(1800.0)
    reader.stop()
    sim.stop()
    assert measured == pytest.approx(battery[-1] / battery[0], rel=0.01)


def test_pushed_poses_with_external_clock(shared_dir: Path) -> None:
    """Poses pushed at 100 Hz (as from the robot simulator's callback), feed as clock: the analytic dose."""
    path, bar, y = _diagonal_pass()
    truth = _analytic_dose(shared_dir, y)
    feed = LampPoseFeed()
    sim = SimulatedSensorArray(
        _seed_lamp(shared_dir),
        bar,
        feed,
        quirks=SensorQuirks.ideal(),
        clock=feed.latest_time_s,
        time_scale=math.inf,
        duration_s=path.duration_s,
    )
    reader = SensorArrayReader(sim.device_path).start()
    sim.start()
    for t in np.arange(0.0, path.duration_s + 0.05, 0.01):
        s = min(t / path.duration_s, 1.0)
        feed.push(t, (1 - s) * path.positions_m[0] + s * path.positions_m[1], path.axes[0], bool(t < path.duration_s))
        time.sleep(0.0005)
    assert sim.wait(60.0)
    assert reader.wait_for_lines(sim.loops, 15.0)
    reader.stop()
    sim.stop()
    measured = reader.snapshot().dose_j_per_m2
    np.testing.assert_array_less(np.abs(measured - truth), 0.1 + 0.005 * truth)
