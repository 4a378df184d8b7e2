"""The connection to rosbridge_server (roslibpy, JSON frames): topics, actions, the robot's clock, reconnection."""

from __future__ import annotations

import logging
import math
import threading
import time
import urllib.parse
from collections.abc import Callable
from typing import Any

from app.exceptions import RobotFaultError

log = logging.getLogger(__name__)

RECONNECT_MAX_DELAY_S = 2.0
"""roslibpy's factory retries with a growing delay; capped so that a restarted bridge is found within ~2 s."""


def parse_robot_url(url: str) -> tuple[str, int]:
    """``ws://HOST:PORT`` → (host, port).

    Raises:
        RobotFaultError: not a ws:// URL with a host and port.
    """
    u = urllib.parse.urlparse(url)
    if u.scheme != "ws" or not u.hostname or u.port is None:
        raise RobotFaultError(f"robot address {url!r} must look like ws://HOST:PORT (rosbridge's websocket)")
    return u.hostname, int(u.port)


def stamp_s(stamp: dict[str, Any]) -> float:
    """A ROS time {secs, nsecs} [s]."""
    return float(stamp["secs"]) + 1e-9 * float(stamp["nsecs"])


def to_stamp(t_s: float) -> dict[str, int]:
    """[s] → a ROS time (or duration) {secs, nsecs}; nsecs in [0, 1e9)."""
    secs = int(t_s // 1)
    nsecs = round((t_s - secs) * 1e9)
    if nsecs >= 1_000_000_000:
        secs, nsecs = secs + 1, nsecs - 1_000_000_000
    return {"secs": secs, "nsecs": nsecs}


class RosBridge:
    """One rosbridge connection: roslibpy reconnects by itself; this keeps the topics and says what happened.

    ``events`` lists what the connection did ("connected", "connection lost", "reconnected") with wall times;
    ``on_event`` callbacks get each message as it happens (the web app shows them).
    """

    def __init__(self, url: str, *, timeout_s: float = 5.0) -> None:
        """Connect to ``ws://HOST:PORT`` (blocking up to ``timeout_s``).

        Raises:
            RobotFaultError: nothing answers at the address.
        """
        import roslibpy
        from roslibpy.comm.comm_autobahn import AutobahnRosBridgeClientFactory

        AutobahnRosBridgeClientFactory.set_max_delay(RECONNECT_MAX_DELAY_S)
        AutobahnRosBridgeClientFactory.set_initial_delay(0.2)
        self.url = url
        host, port = parse_robot_url(url)
        self.events: list[tuple[float, str]] = []
        self._listeners: list[Callable[[str], None]] = []
        self._lock = threading.Lock()
        self._connected = threading.Event()
        self._ever = False
        self.drops = 0
        """How many times the connection was lost."""
        self._topics: dict[tuple[str, str], Any] = {}
        self._callbacks: dict[tuple[str, str], list[Callable[[dict[str, Any]], None]]] = {}
        self.ros = roslibpy.Ros(host=host, port=port)
        self.ros.on("close", self._on_close)
        self.ros.on("ready", self._on_ready)
        try:
            self.ros.run(timeout=math.ceil(timeout_s))
        except Exception:
            self.ros.terminate() if self.ros.is_connected else None
            raise RobotFaultError(
                f"no rosbridge answers at {url} within {timeout_s:.0f} s: is `roslaunch rosbridge_server"
                " rosbridge_websocket.launch` running on the robot, and the address right?"
            ) from None
        self._on_ready(None)

    # ---- connection state ---------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether the websocket is open now."""
        return self._connected.is_set() and bool(self.ros.is_connected)

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until connected (True) or the timeout passes (False)."""
        return self._connected.wait(timeout_s)

    def on_event(self, listener: Callable[[str], None]) -> None:
        """Call ``listener(message)`` on every connection event (from roslibpy's thread)."""
        self._listeners.append(listener)

    def _say(self, message: str) -> None:
        with self._lock:
            self.events.append((time.time(), message))
        log.info("robot %s: %s", self.url, message)
        for fn in list(self._listeners):
            try:
                fn(message)
            except Exception:
                log.exception("connection listener failed")

    def _on_ready(self, _proto: Any) -> None:
        if self._connected.is_set():
            return
        self._connected.set()
        self._say(f"reconnected to {self.url}" if self._ever else f"connected to {self.url}")
        self._ever = True

    def _on_close(self, _proto: Any) -> None:
        if not self._connected.is_set():
            return
        self._connected.clear()
        self.drops += 1
        self._say(f"connection to {self.url} lost; reconnecting")

    # ---- topics and actions -------------------------------------------------------------------
    def topic(self, name: str, msg_type: str, **options: Any) -> Any:
        """The roslibpy Topic for (name, type), created once (options only on creation, e.g. queue_length)."""
        import roslibpy

        key = (name, msg_type)
        with self._lock:
            if key not in self._topics:
                self._topics[key] = roslibpy.Topic(self.ros, name, msg_type, **options)
            return self._topics[key]

    def publish(self, name: str, msg_type: str, message: dict[str, Any]) -> None:
        """Publish a message (dropped silently while the connection is down: the robot's timeouts act)."""
        import roslibpy

        if not self.connected:
            return
        topic = self.topic(name, msg_type, queue_size=1)
        if not topic.is_advertised:
            topic.advertise()
        topic.publish(roslibpy.Message(message))

    def subscribe(self, name: str, msg_type: str, callback: Callable[[dict[str, Any]], None], **options: Any) -> Any:
        """Subscribe ``callback(message dict)`` (called in roslibpy's thread: keep it short); returns the Topic.

        Several callbacks may share one topic (roslibpy subscribes a Topic once).
        """
        key = (name, msg_type)
        with self._lock:
            self._callbacks.setdefault(key, []).append(callback)
        topic = self.topic(name, msg_type, **options)
        if not topic.is_subscribed:
            topic.subscribe(lambda message: self._dispatch(key, message))
        return topic

    def unsubscribe(self, name: str, msg_type: str, callback: Callable[[dict[str, Any]], None]) -> None:
        """Stop calling ``callback`` for the topic; the last one gone, rosbridge stops sending it (a cloud is 10 MB)."""
        key = (name, msg_type)
        with self._lock:
            cbs = self._callbacks.get(key, [])
            if callback in cbs:
                cbs.remove(callback)
            topic = self._topics.pop(key, None) if not cbs else None
        if topic is not None and topic.is_subscribed:
            topic.unsubscribe()

    def _dispatch(self, key: tuple[str, str], message: dict[str, Any]) -> None:
        with self._lock:
            cbs = list(self._callbacks.get(key, []))
        for fn in cbs:
            try:
                fn(message)
            except Exception:
                log.exception("callback of %s failed", key[0])

    def action_client(self, server: str, action_type: str) -> Any:
        """A ROS 1 actionlib client (roslibpy.ros1.actionlib) for ``server`` (blocks until its status arrives).

        Raises:
            RobotFaultError: the action server does not answer.
        """
        from roslibpy.ros1.actionlib import ActionClient

        try:
            return ActionClient(self.ros, server, action_type)
        except Exception as exc:
            raise RobotFaultError(
                f"the action server '{server}' ({action_type}) does not answer through {self.url}: {exc}"
            ) from None

    def topic_types(self, timeout_s: float = 5.0) -> dict[str, str]:
        """Every topic the robot's master knows, with its type (rosapi)."""
        done = threading.Event()
        out: dict[str, str] = {}

        def got(result: dict[str, Any]) -> None:
            out.update(zip(result.get("topics", []), result.get("types", []), strict=False))
            done.set()

        self.ros.get_topics(got, lambda _err: done.set())
        done.wait(timeout_s)
        return out

    def close(self) -> None:
        """Close the connection (topics unsubscribed); the reactor keeps running for other connections."""
        for topic in list(self._topics.values()):
            try:
                if topic.is_subscribed:
                    topic.unsubscribe()
                if topic.is_advertised:
                    topic.unadvertise()
            except Exception:
                log.debug("could not release topic %s", topic.name)
        self._connected.clear()
        self._ever = False
        try:
            self.ros.close()
        except Exception:
            log.debug("close of %s timed out", self.url)
