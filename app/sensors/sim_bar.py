"""A simulated UV sensor array: virtual sensors in the scene that print the board's protocol on a pty.

The sensors read the simulated lamp through the one irradiance function, with the real sensors'
quirks (calibration within ±1 mW/cm², the firmware's noise gate, ADC steps, saturation), integrate
like the firmware (dose += reading × loop time) and print the same "56.37, 46.34, ..." lines (CR LF) on
a pseudo-terminal, so the app reads them through pyserial exactly as it reads the board.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.dose.irradiance import Occluder, irradiance_w_per_m2
from app.dose.lamp import Lamp
from app.exceptions import InputError
from app.lamp_path import LampPath
from app.sensors.lamp_state import LampState, lamp_state_from_path
from app.sensors.pty_port import PtyBoard

if TYPE_CHECKING:
    from app.planning.region import Region

FloatArray = npt.NDArray[np.float64]


def default_sensor_bar(
    center_m: npt.ArrayLike = (0.0, 0.0, 0.0),
    direction: npt.ArrayLike = (1.0, 0.0, 0.0),
    *,
    length_m: float = 1.0,
    count: int = 15,
) -> FloatArray:
    """The paper's array: ``count`` sensors evenly spaced on a bar, world frame.

    Sensor i sits at (i + ½)·L/N − L/2 along the bar from its centre: pitch L/N (6.7 cm for the
    paper's 15 on 1 m) with half a pitch to each end.

    Args:
        center_m: Centre of the bar, shape (3,) [m] (e.g. the demo table's top centre).
        direction: Along the bar, shape (3,), normalised here.
        length_m: Bar length [m].
        count: Number of sensors.

    Returns:
        Sensor positions, shape (count, 3) [m].
    """
    c = np.asarray(center_m, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    if not (np.linalg.norm(d) > 1e-12 and length_m > 0 and isinstance(count, int) and count >= 1):
        raise InputError(
            f"a sensor bar needs a non-zero direction, length > 0 and count ≥ 1; got {d}, {length_m}, {count}"
        )
    s = ((np.arange(count) + 0.5) / count - 0.5) * length_m
    return c[None, :] + s[:, None] * (d / np.linalg.norm(d))[None, :]


def sensor_bar_on_region(region: Region, *, length_m: float = 1.0, count: int = 15) -> FloatArray:
    """Where the simulated bar lies on a marked region: through its centre, along the lanes, on its plane.

    The bar runs along the plane's x axis (the region's longest direction, the lanes' direction) through
    the centre of the polygon's bounding box, shortened to the region's extent along it, so every sensor
    sits on the region. The CLI's ``--sensor-bar`` run and the web app's simulated bar both place it here.

    Args:
        region: The marked region.
        length_m: Longest bar [m] (the paper's is 1 m).
        count: Number of sensors.

    Returns:
        Sensor positions, shape (count, 3) [m], world frame.
    """
    u0, v0, u1, v1 = region.shape.bounds
    centre = region.plane.to_world(np.array([[(u0 + u1) / 2, (v0 + v1) / 2]]))[0]
    direction = region.plane.T_world_plane[:3, 0]
    return default_sensor_bar(centre, direction, length_m=min(length_m, u1 - u0), count=count)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorQuirks:
    """The real sensors' imperfections (numbers and their reasons in docs/sensors.md)."""

    tolerance_w_per_m2: float = 10.0
    """The sensor's stated accuracy, ±1 mW/cm² [W/m²]; every reading stays within it up to ``tolerance_range``."""
    tolerance_range_w_per_m2: float = 280.0
    """Irradiance up to which the tolerance is guaranteed: the seed lamp's peak, 27 mW/cm² at 0.30 m [W/m²]."""
    offset_max_w_per_m2: float = 3.0
    """Largest calibration offset [W/m²]; below the noise gate, so a dark sensor reads exactly 0."""
    gain_error_max: float = 0.024
    """Largest relative calibration gain error."""
    noise_gate_w_per_m2: float = 4.0
    """Readings below this count as 0 (the firmware's gate; the recordings' smallest step is 4–4.7 W/m²)."""
    saturation_w_per_m2: float = 400.0
    """Highest reading (ADC full scale) [W/m²]; the recordings read 31 mW/cm² unclipped."""
    adc_step_w_per_m2: float = 400.0 / 1023.0
    """Reading resolution: full scale over a 10-bit ADC [W/m²]."""

    def __post_init__(self) -> None:
        """Check that the calibration spread fits inside the stated tolerance."""
        for f in dataclasses.fields(self):
            if not getattr(self, f.name) >= 0:
                raise InputError(f"sensor quirk {f.name} = {getattr(self, f.name)} is not allowed: it must be ≥ 0")
        worst = (
            self.offset_max_w_per_m2 + self.gain_error_max * self.tolerance_range_w_per_m2 + self.adc_step_w_per_m2 / 2
        )
        if worst > self.tolerance_w_per_m2 + 1e-12:
            raise InputError(
                f"calibration spread up to {worst:.2f} W/m² exceeds the tolerance {self.tolerance_w_per_m2} W/m²:"
                " lower offset_max_w_per_m2 or gain_error_max"
            )

    @staticmethod
    def ideal() -> SensorQuirks:
        """Perfect sensors: exact readings, no gate, no steps, no saturation."""
        return SensorQuirks(
            offset_max_w_per_m2=0.0,
            gain_error_max=0.0,
            noise_gate_w_per_m2=0.0,
            saturation_w_per_m2=math.inf,
            adc_step_w_per_m2=0.0,
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorCalibration:
    """Each sensor's fixed calibration error: reading = gain·E + offset (before gate, steps, saturation)."""

    gain: FloatArray
    """Shape (N,)."""
    offset_w_per_m2: FloatArray
    """Shape (N,) [W/m²]."""

    @staticmethod
    def draw(count: int, quirks: SensorQuirks, seed: int = 0) -> SensorCalibration:
        """Uniform within the quirks' bounds, reproducible with ``seed``."""
        rng = np.random.default_rng(seed)
        g = 1.0 + rng.uniform(-quirks.gain_error_max, quirks.gain_error_max, count)
        o = rng.uniform(-quirks.offset_max_w_per_m2, quirks.offset_max_w_per_m2, count)
        return SensorCalibration(gain=g, offset_w_per_m2=o)


def sensor_readings_w_per_m2(
    true_w_per_m2: npt.ArrayLike, calibration: SensorCalibration, quirks: SensorQuirks
) -> FloatArray:
    """What the board reads for true irradiances, shape (..., N) [W/m²]: calibration, saturation, ADC steps, gate."""
    e = np.asarray(true_w_per_m2, dtype=np.float64)
    r = np.clip(calibration.gain * e + calibration.offset_w_per_m2, 0.0, quirks.saturation_w_per_m2)
    if quirks.adc_step_w_per_m2 > 0:
        r = np.round(r / quirks.adc_step_w_per_m2) * quirks.adc_step_w_per_m2
    return np.where(r < quirks.noise_gate_w_per_m2, 0.0, r)


class SimulatedSensorArray(PtyBoard):
    """Virtual sensors that print cumulative doses on a pseudo-terminal, one line per firmware loop."""

    thread_name = "simulated UV sensors"

    def __init__(
        self,
        lamp: Lamp,
        sensor_positions_m: npt.ArrayLike,
        lamp_state: LampState | LampPath,
        *,
        normals: npt.ArrayLike | None = None,
        quirks: SensorQuirks | None = None,
        seed: int = 0,
        loop_period_s: float = 0.015,
        time_scale: float = 1.0,
        clock: Callable[[], float] | None = None,
        duration_s: float | None = None,
        occluder: Occluder | None = None,
        apply_decay: bool = False,
        decimals: int = 2,
        output: str = "dose",
    ) -> None:
        """Place the sensors (the pty exists from here on; ``device_path`` is what the reader opens).

        Args:
            lamp: The simulated lamp.
            sensor_positions_m: Shape (N, 3) [m], world frame (see :func:`default_sensor_bar`).
            lamp_state: lamp_state(t) -> (position, axis, on), or a LampPath.
            normals: Sensor normals (N, 3); default +z (face up, towards a lamp above).
            quirks: Sensor imperfections; default :class:`SensorQuirks`; ``SensorQuirks.ideal()`` for none.
            seed: Seed of the calibration draw.
            loop_period_s: Firmware loop time [s].
            time_scale: Simulated seconds per wall second (1 real time, 20 faster, inf as fast as read).
            clock: External simulated time [s] (e.g. ``LampPoseFeed.latest_time_s`` or the robot simulator's):
                the loop then runs every ``loop_period_s`` of that time up to its current value, so
                ``lamp_state`` must answer any time up to it. None: one loop per line from t = 0.
            duration_s: Stop after this much simulated time [s] (``done`` is set); None runs until ``stop``.
            occluder: World model: shadowed sensors get nothing.
            apply_decay: Scale the lamp by ``lamp.power_factor(t)``.
            decimals: Decimals printed (the firmware prints 2).
            output: "dose" prints cumulative J/m² (the paper's firmware); "irradiance" prints each loop's
                readings in mW/cm² (a firmware that leaves the integration to the host).
        """
        x = np.array(sensor_positions_m, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 1:
            raise InputError(f"sensor positions must have shape (N, 3); got {x.shape}")
        n = np.tile([0.0, 0.0, 1.0], (x.shape[0], 1)) if normals is None else np.array(normals, dtype=np.float64)
        if n.shape != x.shape:
            raise InputError(f"sensor normals must have shape {x.shape}; got {n.shape}")
        if output not in ("dose", "irradiance"):
            raise InputError(f"simulated sensor output '{output}' is not one of ['dose', 'irradiance']")
        if not (loop_period_s > 0 and time_scale > 0):
            raise InputError(f"loop period {loop_period_s} s and time scale {time_scale} must be > 0")
        super().__init__()
        self.lamp = lamp
        self.positions_m = x
        self.normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.lamp_state = lamp_state_from_path(lamp_state) if isinstance(lamp_state, LampPath) else lamp_state
        self.quirks = quirks or SensorQuirks()
        self.calibration = SensorCalibration.draw(x.shape[0], self.quirks, seed)
        self.loop_period_s = float(loop_period_s)
        self.time_scale = float(time_scale)
        self.clock = clock
        self.duration_s = duration_s
        self.occluder = occluder
        self.apply_decay = apply_decay
        self.decimals = decimals
        self.output = output
        self._lock = threading.Lock()
        self._dose = np.zeros(x.shape[0])
        self._t: float | None = None
        self.loops = 0

    @property
    def count(self) -> int:
        """Number of sensors."""
        return int(self.positions_m.shape[0])

    @property
    def dose_j_per_m2(self) -> FloatArray:
        """The firmware's totals so far (unrounded), shape (N,) [J/m²]."""
        with self._lock:
            return self._dose.copy()

    def true_irradiance_w_per_m2(self, time_s: float | npt.ArrayLike) -> FloatArray:
        """What the lamp puts on each sensor, before the sensors' quirks [W/m²].

        Args:
            time_s: One time, or times shape (M,) [s] (evaluated in one call of the irradiance function).

        Returns:
            Shape (N,) for one time, (M, N) for several.
        """
        times = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
        states = [self.lamp_state(float(t)) for t in times]
        on = np.array([st[2] for st in states], dtype=bool)
        e = np.zeros((times.size, self.count))
        if np.any(on):
            p = np.array([st[0] for st, lit in zip(states, on, strict=True) if lit])
            a = np.array([st[1] for st, lit in zip(states, on, strict=True) if lit])
            e[on] = irradiance_w_per_m2(self.lamp, p, a, self.positions_m, self.normals, occluder=self.occluder)
        if self.apply_decay:
            e *= self.lamp.power_factor(times)[:, None]
        return e[0] if np.ndim(time_s) == 0 else e

    def step(self, time_s: float) -> bytes:
        """One firmware loop at simulated time ``time_s``: read, integrate since the last loop, format the line."""
        return self.step_many([time_s])[0]

    def step_many(self, times_s: npt.ArrayLike) -> list[bytes]:
        """Consecutive firmware loops at increasing times, with one irradiance evaluation for all of them.

        Batching matters: the irradiance kernel is compiled and parallel, so a call costs about the same
        for 1 or 100 lamp poses (and much more than a loop's 15 ms on a busy machine).
        """
        times = np.asarray(times_s, dtype=np.float64).reshape(-1)
        if times.size == 0:
            return []
        readings = sensor_readings_w_per_m2(self.true_irradiance_w_per_m2(times), self.calibration, self.quirks)
        lines = []
        for t, reading in zip(times, readings, strict=True):
            with self._lock:
                if self._t is not None and t > self._t:
                    self._dose += reading * (t - self._t)
                if self._t is None or t > self._t:
                    self._t = float(t)
                dose = self._dose.copy()
            self.loops += 1
            values = dose if self.output == "dose" else reading / 10.0  # W/m² → mW/cm² at the edge
            lines.append((", ".join(f"{v:.{self.decimals}f}" for v in values) + "\r\n").encode())
        return lines

    def _play(self) -> None:
        if self.clock is not None:
            self._follow_clock(self.clock)
        else:
            self._paced()

    def _paced(self) -> None:
        """Internal clock: batches of loops (64 when unpaced, ~0.1 s of simulated time when paced)."""
        wall0 = time.monotonic()
        fast = math.isinf(self.time_scale)
        batch = 64 if fast else max(1, round(0.1 * self.time_scale / self.loop_period_s))
        k = 0
        while not self._stop.is_set():
            ks = np.arange(k, k + batch)
            if self.duration_s is not None:
                ks = ks[: max(1, int(np.searchsorted(ks * self.loop_period_s, self.duration_s, side="left")) + 1)]
            for kk, line in zip(ks, self.step_many(ks * self.loop_period_s), strict=True):
                if not fast:
                    delay = wall0 + kk * self.loop_period_s / self.time_scale - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        return
                self.port.write_line(line, wait_s=1.0 if fast else 0.0)
                if self._stop.is_set():
                    return
            k = int(ks[-1]) + 1
            if self.duration_s is not None and ks[-1] * self.loop_period_s >= self.duration_s:
                return

    def _follow_clock(self, clock: Callable[[], float]) -> None:
        """Loop every ``loop_period_s`` of the external clock's time, catching up (in batches) when it runs ahead."""
        fast = math.isinf(self.time_scale)
        poll_s = 0.001 if fast else self.loop_period_s / self.time_scale
        t_next: float | None = None
        while not self._stop.is_set():
            now = clock()
            if t_next is None and math.isfinite(now):
                t_next = now
            if t_next is not None and t_next <= now:
                n = min(int((now - t_next) / self.loop_period_s) + 1, 256)
                ts = t_next + self.loop_period_s * np.arange(n)
                if self.duration_s is not None:
                    ts = ts[: int(np.searchsorted(ts, self.duration_s, side="left")) + 1]
                for line in self.step_many(ts):
                    self.port.write_line(line, wait_s=1.0 if fast else 0.0)
                t_next = float(ts[-1]) + self.loop_period_s
                if self.duration_s is not None and ts[-1] >= self.duration_s:
                    return
                continue
            self._stop.wait(poll_s)
