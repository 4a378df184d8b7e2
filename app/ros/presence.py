"""UV-C presence on a robot on ROS: a presence topic and, optionally, new returns of the base laser.

Both report to any ``report(source, cause | None)`` callable — the job layer's AreaMonitor.report — from
roslibpy's thread: a cause in plain words when a person is in the treated area, None when it is clear.
The laser watch takes the first scan it receives as the empty room; a beam whose range is within
``laser_radius_m`` and ``laser_margin_m`` nearer than that beam's range then is a new return (a person
walking up to the robot). A lost connection does not clear a held area.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from app.ros.bridge import RosBridge
from app.ros.profile import RobotProfile

Report = Callable[[str, "str | None"], None]
"""report(source, cause): a person seen (cause in words) or the area clear again (None)."""

PRESENCE_SOURCE = "ros presence"
LASER_SOURCE = "base laser"


def new_returns(
    baseline_m: npt.ArrayLike, ranges_m: npt.ArrayLike, *, radius_m: float, margin_m: float
) -> npt.NDArray[np.bool_]:
    """Which beams of a scan are new returns: finite, within radius_m, and margin_m nearer than the baseline's.

    A beam the baseline saw nothing on (inf or NaN: nothing within the laser's range) counts as far away.
    """
    base = np.asarray(baseline_m, dtype=np.float64)
    r = np.asarray(ranges_m, dtype=np.float64)
    if base.shape != r.shape:  # another laser set-up: compare nothing rather than misalign beams
        return np.zeros(r.shape, dtype=bool)
    base = np.where(np.isfinite(base), base, np.inf)
    return np.isfinite(r) & (r > 0) & (r <= radius_m) & (r < base - margin_m)


class RosAreaWatch:
    """Feeds a presence report from the profile's presence topic and (when enabled) the base laser."""

    def __init__(self, bridge: RosBridge, profile: RobotProfile, report: Report) -> None:
        """Watch ``bridge``'s robot for people; call start() to subscribe."""
        self.bridge, self.profile, self.report = bridge, profile, report
        self._baseline: npt.NDArray[np.float64] | None = None
        self._lock = threading.Lock()
        self._subscribed: list[tuple[str, str, Callable[[dict[str, Any]], None]]] = []

    def start(self) -> RosAreaWatch:
        """Subscribe to the presence topic and the laser (as the profile says); returns self."""
        if self.profile.presence:
            self._subscribe(self.profile.presence, "std_msgs/Bool", self._on_presence)
        if self.profile.laser_radius_m > 0 and self.profile.laser_scan:
            self._subscribe(self.profile.laser_scan, "sensor_msgs/LaserScan", self._on_scan)
        return self

    def rebaseline(self) -> None:
        """Take the next laser scan as the empty room (e.g. when the supervisor arms the lamp)."""
        with self._lock:
            self._baseline = None

    def close(self) -> None:
        """Unsubscribe."""
        for name, kind, cb in self._subscribed:
            self.bridge.unsubscribe(name, kind, cb)
        self._subscribed.clear()

    def _subscribe(self, name: str, kind: str, cb: Callable[[dict[str, Any]], None]) -> None:
        self.bridge.subscribe(name, kind, cb)
        self._subscribed.append((name, kind, cb))

    def _on_presence(self, message: dict[str, Any]) -> None:
        present = bool(message.get("data", False))
        self.report(PRESENCE_SOURCE, f"person in the area (reported on {self.profile.presence})" if present else None)

    def _on_scan(self, message: dict[str, Any]) -> None:
        ranges = np.array([np.nan if v is None else v for v in message.get("ranges", [])], dtype=np.float64)
        with self._lock:
            if self._baseline is None or self._baseline.shape != ranges.shape:
                self._baseline = ranges
                return
            base = self._baseline
        new = new_returns(base, ranges, radius_m=self.profile.laser_radius_m, margin_m=self.profile.laser_margin_m)
        if np.any(new):
            nearest = float(np.min(ranges[new]))
            self.report(
                LASER_SOURCE,
                f"something new {nearest:.2f} m from the robot on {self.profile.laser_scan}"
                f" ({int(new.sum())} beams within {self.profile.laser_radius_m:g} m)",
            )
        else:
            self.report(LASER_SOURCE, None)
