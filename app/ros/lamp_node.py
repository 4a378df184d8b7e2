#!/usr/bin/env python
"""The UV lamp node, run on the robot: /uv_lamp/command (Bool) drives a relay over pyserial; off by itself after 0.5 s.

One file that runs under the robot's Python 2.7 (ROS Melodic) and Python 3 (Noetic): no f-strings, no
annotations, no keyword-only arguments, no ``nonlocal``; tests/test_ros_lamp_node.py checks that subset.
Copy it to the robot and run it there (docs/ros.md):

    python lamp_node.py _port:=/dev/ttyUSB0        (with the robot's ROS environment sourced)

The lamp is on only while commands keep coming: a True command holds it on for ``~timeout`` (0.5 s), so a
lost connection, a crashed supervisor or a stuck bridge switches it off by itself. ``/uv_lamp/state`` is the
relay's state as switched, at 10 Hz and on every change.
"""

# pyright: reportMissingImports=false
# (rospy and std_msgs are the robot's.)

from __future__ import absolute_import, division, print_function

import binascii
import threading
import time

WATCHDOG_S = 0.5
"""Without a True command for this long the lamp goes off [s]."""
RELAY_ON = "A00101A2"
RELAY_OFF = "A00100A1"
"""Default relay frames (hex): the common single-channel USB serial relay (LCUS-1, CH340, 9600 baud)."""


class LampWatchdog(object):
    """The lamp's rule: on while True commands arrive at least every ``timeout_s`` seconds, off otherwise."""

    def __init__(self, timeout_s=WATCHDOG_S, clock=time.time):
        """Start off; ``clock()`` gives seconds."""
        self.timeout_s = float(timeout_s)
        self.clock = clock
        self._lock = threading.Lock()
        self._on_until = None

    def command(self, on):
        """A command arrived: True holds the lamp on for another timeout, False switches it off now."""
        with self._lock:
            self._on_until = self.clock() + self.timeout_s if on else None

    def off(self):
        """Switch off now (run-stop, shutdown)."""
        with self._lock:
            self._on_until = None

    def is_on(self):
        """Whether the lamp should be on now."""
        with self._lock:
            return self._on_until is not None and self.clock() < self._on_until


class SerialRelay(object):
    """A relay behind a serial port (pyserial URL or device): writes one frame per switch."""

    def __init__(self, port, baud=9600, on_hex=RELAY_ON, off_hex=RELAY_OFF):
        """Open the port (``loop://`` for a dry run)."""
        import serial

        self.port = serial.serial_for_url(port, baudrate=int(baud), timeout=0.1)
        self.on_frame = binascii.unhexlify(on_hex)
        self.off_frame = binascii.unhexlify(off_hex)
        self.state = None

    def set(self, on):
        """Switch the relay (writes only on a change)."""
        on = bool(on)
        if on != self.state:
            self.port.write(self.on_frame if on else self.off_frame)
            self.port.flush()
            self.state = on
        return on

    def close(self):
        """Off, then close the port."""
        try:
            self.set(False)
        finally:
            self.port.close()


def main():
    """The node: ~port, ~baud, ~on_hex, ~off_hex, ~timeout parameters; /uv_lamp/command in, /uv_lamp/state out."""
    import rospy
    from std_msgs.msg import Bool

    rospy.init_node("uv_lamp")
    relay = SerialRelay(
        rospy.get_param("~port", "/dev/ttyUSB0"),
        rospy.get_param("~baud", 9600),
        rospy.get_param("~on_hex", RELAY_ON),
        rospy.get_param("~off_hex", RELAY_OFF),
    )
    watchdog = LampWatchdog(rospy.get_param("~timeout", WATCHDOG_S))
    state_pub = rospy.Publisher("/uv_lamp/state", Bool, queue_size=1, latch=True)

    def on_command(msg):
        watchdog.command(msg.data)
        state_pub.publish(Bool(data=relay.set(watchdog.is_on())))

    rospy.Subscriber("/uv_lamp/command", Bool, on_command, queue_size=1)
    rospy.on_shutdown(relay.close)
    rate = rospy.Rate(50)
    tick = 0
    relay.set(False)
    while not rospy.is_shutdown():
        before = relay.state
        now_on = relay.set(watchdog.is_on())
        tick += 1
        if now_on != before or tick % 5 == 0:
            state_pub.publish(Bool(data=now_on))
        try:
            rate.sleep()
        except rospy.ROSInterruptException:
            break


if __name__ == "__main__":
    main()
