"""What the robot reports through rosbridge: joints by name (subsets merged by stamp), odometry, run-stop, lamp."""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from app.geometry import planar_pose
from app.ros.bridge import RosBridge, stamp_s
from app.ros.profile import RobotProfile

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class JointSample:
    """The planner's joints (and the head's) at one robot time."""

    stamp_s: float
    """Robot clock (the message header's stamp) [s]."""
    q: FloatArray
    """Planner joints, PLANNER_JOINTS order, shape (8,) [m, rad]."""
    head_pan_tilt_rad: FloatArray
    """Head pan and tilt, shape (2,) [rad] (NaN until reported)."""
    received_s: float
    """Local wall clock when the last message of this sample arrived [s]."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class OdomSample:
    """One /odom message: planar pose and body velocities in the odom frame."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_m_per_s: float
    w_rad_per_s: float

    def T_odom_base(self, at_s: float | None = None, *, max_extrapolation_s: float = 0.1) -> FloatArray:
        """The base pose (4, 4), extrapolated with the body velocities to ``at_s`` (≤ 0.1 s either way)."""
        dt = 0.0 if at_s is None else float(np.clip(at_s - self.stamp_s, -max_extrapolation_s, max_extrapolation_s))
        yaw = self.yaw_rad + self.w_rad_per_s * dt
        mid = self.yaw_rad + 0.5 * self.w_rad_per_s * dt
        x = self.x_m + self.v_m_per_s * math.cos(mid) * dt
        y = self.y_m + self.v_m_per_s * math.sin(mid) * dt
        return planar_pose(x, y, yaw)


def yaw_from_quaternion(q: dict[str, float]) -> float:
    """Yaw [rad] of a geometry_msgs/Quaternion (x, y, z, w) about +z."""
    return math.atan2(2.0 * (q["w"] * q["z"] + q["x"] * q["y"]), 1.0 - 2.0 * (q["y"] ** 2 + q["z"] ** 2))


class RobotMonitor:
    """Subscribes to the robot's state topics and keeps the latest of each, with the robot's clock offset.

    Joint states are matched by name: a message may carry any subset (the Fetch's gripper comes apart). A
    planner sample is complete when all 8 joints carry the same stamp, or when a newer stamp arrives.
    """

    def __init__(self, bridge: RosBridge, profile: RobotProfile) -> None:
        """Subscribe to joint states, odometry, the robot state and the lamp state."""
        self.bridge, self.profile = bridge, profile
        self._lock = threading.Lock()
        self._index = {name: k for k, name in enumerate(profile.arm_joints)}
        self._head_index = {name: k for k, name in enumerate(profile.head_joints)}
        self._q = np.full(8, np.nan)
        self._head = np.full(2, np.nan)
        self._pending: float | None = None
        self._pending_seen: set[str] = set()
        self._offsets: collections.deque[float] = collections.deque(maxlen=400)
        self._recent: collections.deque[float] = collections.deque(maxlen=1000)
        self._listeners: list[Callable[[JointSample], None]] = []
        self.latest: JointSample | None = None
        self.odom: OdomSample | None = None
        self.odom_history: collections.deque[OdomSample] = collections.deque(maxlen=500)
        self.joint_history: collections.deque[JointSample] = collections.deque(maxlen=500)
        self.runstopped: bool | None = None
        self.lamp_on: bool | None = None
        self.lamp_stamp_s: float | None = None
        self.joint_messages = 0
        bridge.subscribe(profile.joint_states, "sensor_msgs/JointState", self._on_joints, queue_length=100)
        bridge.subscribe(profile.odom, "nav_msgs/Odometry", self._on_odom, queue_length=10)
        bridge.subscribe(profile.robot_state, "fetch_driver_msgs/RobotState", self._on_robot_state, throttle_rate=50)
        bridge.subscribe(profile.lamp_state, "std_msgs/Bool", self._on_lamp)

    def add_listener(self, listener: Callable[[JointSample], None]) -> None:
        """Call ``listener(sample)`` for every complete planner sample (in roslibpy's thread: be quick)."""
        self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[JointSample], None]) -> None:
        """Stop calling ``listener``."""
        if listener in self._listeners:
            self._listeners.remove(listener)

    # ---- the robot's clock --------------------------------------------------------------------
    def _stamp(self, msg: dict[str, Any], now: float) -> float:
        s = stamp_s(msg["header"]["stamp"]) if "header" in msg else 0.0
        if s <= 0.0:  # an unstamped message: the robot's clock is ours minus the latency we have seen
            return self.robot_now(now)
        with self._lock:
            self._offsets.append(now - s)
        return s

    def robot_now(self, now: float | None = None) -> float:
        """The robot's clock now [s]: our wall clock minus the smallest recent (arrival − stamp)."""
        now = time.time() if now is None else now
        with self._lock:
            offset = min(self._offsets) if self._offsets else 0.0
        return now - offset

    # ---- callbacks (roslibpy's thread) --------------------------------------------------------
    def _on_joints(self, msg: dict[str, Any]) -> None:
        now = time.time()
        s = self._stamp(msg, now)
        out: list[JointSample] = []
        with self._lock:
            self.joint_messages += 1
            names, pos = msg.get("name", []), msg.get("position", [])
            mine = [(self._index[n], p) for n, p in zip(names, pos, strict=False) if n in self._index]
            for n, p in zip(names, pos, strict=False):
                if n in self._head_index:
                    self._head[self._head_index[n]] = p
            if not mine:
                return
            if self._pending is not None and s > self._pending:
                out.append(self._sample(self._pending, now))  # the older stamp had only part of the joints
                self._pending, self._pending_seen = None, set()
            for k, p in mine:
                self._q[k] = p
            self._pending = s
            self._pending_seen |= {self.profile.arm_joints[k] for k, _ in mine}
            if len(self._pending_seen) == 8:
                out.append(self._sample(s, now))
                self._pending, self._pending_seen = None, set()
        for sample in out:
            if not np.all(np.isfinite(sample.q)):
                continue
            self.latest = sample
            self.joint_history.append(sample)
            self._recent.append(sample.received_s)
            for fn in list(self._listeners):
                fn(sample)

    def _sample(self, s: float, now: float) -> JointSample:
        return JointSample(stamp_s=s, q=self._q.copy(), head_pan_tilt_rad=self._head.copy(), received_s=now)

    def _on_odom(self, msg: dict[str, Any]) -> None:
        s = self._stamp(msg, time.time())
        pose, twist = msg["pose"]["pose"], msg["twist"]["twist"]
        o = OdomSample(
            stamp_s=s,
            x_m=float(pose["position"]["x"]),
            y_m=float(pose["position"]["y"]),
            yaw_rad=yaw_from_quaternion(pose["orientation"]),
            v_m_per_s=float(twist["linear"]["x"]),
            w_rad_per_s=float(twist["angular"]["z"]),
        )
        self.odom = o
        self.odom_history.append(o)

    def _on_robot_state(self, msg: dict[str, Any]) -> None:
        self.runstopped = bool(msg.get("runstopped", False))

    def _on_lamp(self, msg: dict[str, Any]) -> None:
        self.lamp_on = bool(msg.get("data", False))
        self.lamp_stamp_s = time.time()

    # ---- queries ------------------------------------------------------------------------------
    def joint_rate_hz(self, window_s: float = 2.0) -> float:
        """Complete planner samples per second over the last ``window_s`` [Hz]."""
        now = time.time()
        with self._lock:
            n = sum(1 for t in self._recent if t >= now - window_s)
        return n / window_s

    def wait_ready(self, timeout_s: float) -> str | None:
        """Wait for joint states and odometry; None when both arrived, else what is missing (plain words)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.latest is not None and self.odom is not None:
                return None
            time.sleep(0.02)
        missing = []
        if self.latest is None:
            seen = "no message" if self.joint_messages == 0 else f"{self.joint_messages} messages without all 8 joints"
            missing.append(f"joint states of {list(self.profile.arm_joints)} on {self.profile.joint_states} ({seen})")
        if self.odom is None:
            missing.append(f"odometry on {self.profile.odom}")
        return f"no {' and no '.join(missing)} within {timeout_s:.1f} s"

    def joints_at(self, t_s: float) -> JointSample | None:
        """The joint sample nearest robot time ``t_s`` from the recent history."""
        with self._lock:
            hist = list(self.joint_history)
        if not hist:
            return None
        return min(hist, key=lambda j: abs(j.stamp_s - t_s))

    def odom_at(self, t_s: float) -> OdomSample | None:
        """The odometry sample nearest robot time ``t_s`` from the recent history."""
        hist = list(self.odom_history)
        if not hist:
            return None
        return min(hist, key=lambda o: abs(o.stamp_s - t_s))

    def close(self) -> None:
        """Stop listening (the bridge's topics stay for others)."""
        self._listeners.clear()
