"""Sources of lamp poses over time for the simulated sensors: a timed path, or poses pushed live."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.lamp_path import LampPath

FloatArray = npt.NDArray[np.float64]
LampState = Callable[[float], tuple[FloatArray, FloatArray, bool]]
"""lamp_state(t [s]) -> (position of the emitting face (3,) [m], optical axis (3,), lamp on)."""


def lamp_state_from_path(path: LampPath) -> LampState:
    """Lamp poses along a timed path: positions and axes interpolated linearly, off outside it."""
    t = path.times_s
    on = path.lamp_on if path.lamp_on is not None else np.ones(t.shape, dtype=bool)

    def state(time_s: float) -> tuple[FloatArray, FloatArray, bool]:
        p = np.array([np.interp(time_s, t, path.positions_m[:, j]) for j in range(3)])
        a = np.array([np.interp(time_s, t, path.axes[:, j]) for j in range(3)])
        k = int(np.searchsorted(t, time_s, side="right")) - 1
        lit = 0 <= k < t.size - 1 and bool(on[k])
        return p, a / max(float(np.linalg.norm(a)), 1e-12), lit

    return state


class LampPoseFeed:
    """Lamp poses pushed as they happen (e.g. from the robot simulator's joint-state callback).

    Called as ``lamp_state(t)`` it interpolates between the pushed poses (dark before the first, the
    last pose held after it); ``latest_time_s`` is the matching clock for :class:`SimulatedSensorArray`.
    """

    def __init__(self, *, keep_s: float = 10.0) -> None:
        """Keep the last ``keep_s`` seconds of poses [s]."""
        self._keep_s = keep_s
        self._lock = threading.Lock()
        self._t: list[float] = []
        self._p: list[FloatArray] = []
        self._a: list[FloatArray] = []
        self._on: list[bool] = []

    def push(self, time_s: float, position_m: npt.ArrayLike, axis: npt.ArrayLike, lamp_on: bool) -> None:
        """Add the lamp pose at ``time_s`` (non-decreasing); ``lamp_on`` holds until the next push."""
        with self._lock:
            if self._t and time_s < self._t[-1]:
                raise InputError(f"lamp pose at t = {time_s} s is older than the last one ({self._t[-1]} s)")
            self._t.append(float(time_s))
            self._p.append(np.asarray(position_m, dtype=np.float64).reshape(3))
            self._a.append(np.asarray(axis, dtype=np.float64).reshape(3))
            self._on.append(bool(lamp_on))
            drop = 0
            while drop < len(self._t) - 2 and self._t[drop + 1] < time_s - self._keep_s:
                drop += 1
            if drop:
                del self._t[:drop], self._p[:drop], self._a[:drop], self._on[:drop]

    def latest_time_s(self) -> float:
        """Time of the last pushed pose [s] (nan before the first)."""
        with self._lock:
            return self._t[-1] if self._t else math.nan

    def __call__(self, time_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """The lamp pose at ``time_s``, linearly interpolated."""
        with self._lock:
            if not self._t or time_s < self._t[0]:
                return np.zeros(3), np.array([0.0, 0.0, -1.0]), False
            k = int(np.searchsorted(self._t, time_s, side="right")) - 1
            if k >= len(self._t) - 1:
                return self._p[-1].copy(), self._a[-1].copy(), self._on[-1]
            w = (time_s - self._t[k]) / max(self._t[k + 1] - self._t[k], 1e-12)
            a = (1 - w) * self._a[k] + w * self._a[k + 1]
            p = (1 - w) * self._p[k] + w * self._p[k + 1]
            return p, a / max(float(np.linalg.norm(a)), 1e-12), self._on[k]
