"""The real ROS 1 rig for the ROS tests: roscore + rosbridge_server (../shared/ros) and our simulated Fetch node.

``ros_rig`` (session) starts roscore and rosbridge on free ports from a rig built by ``../shared/ros/setup.sh
BUILD_DIR`` (default ``.ros-build``, or $UVBOT_ROS_BUILD) and skips, saying why, when the rig is absent.
``start_sim_robot(rig, *options)`` runs ``uvbot sim-robot --ros`` as a subprocess in the rig's ROS environment.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
RIG_SRC = ROOT.parent / "shared" / "ros"
BUILD = Path(os.environ.get("UVBOT_ROS_BUILD", ROOT / ".ros-build"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ros_env() -> str:
    return f"source {BUILD}/env.sh; source {BUILD}/master.sh"


@dataclasses.dataclass
class RosRig:
    """A running roscore + rosbridge_server."""

    port: int
    master_port: int

    @property
    def url(self) -> str:
        """rosbridge's websocket."""
        return f"ws://127.0.0.1:{self.port}"

    def kill_bridge(self) -> None:
        """End rosbridge_server (its process group), as a crash or a cut cable would."""
        pid = int((BUILD / "rosbridge.pid").read_text())
        os.killpg(pid, signal.SIGKILL)
        (BUILD / "rosbridge.pid").unlink()

    def restart_bridge(self) -> None:
        """Start rosbridge_server again on the same port (as start.sh does) and wait until it answers."""
        script = RIG_SRC / "src" / "rosbridge_server" / "scripts" / "rosbridge_websocket.py"
        cmd = f"{_ros_env()}; exec /usr/bin/python3 {script} _port:={self.port} _address:=127.0.0.1"
        log = open(BUILD / "rosbridge.log", "ab")  # noqa: SIM115 (the child keeps it)
        proc = subprocess.Popen(["bash", "-c", cmd], stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                                start_new_session=True)  # fmt: skip
        (BUILD / "rosbridge.pid").write_text(str(proc.pid))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError(f"rosbridge did not come back: {BUILD / 'rosbridge.log'}")


@pytest.fixture(scope="session")
def ros_rig() -> Iterator[RosRig]:
    """roscore + rosbridge_server on free ports (skipped with the reason when the rig is absent)."""
    if not (RIG_SRC / "start.sh").is_file():
        pytest.skip(f"the ROS test rig {RIG_SRC} is absent (users don't have ../shared; CI does)")
    if not (BUILD / "env.sh").is_file():
        pytest.skip(f"the ROS rig is not built: run `{RIG_SRC}/setup.sh {BUILD}` as root (.ci/run does)")
    rig = RosRig(port=_free_port(), master_port=_free_port())
    out = subprocess.run([str(RIG_SRC / "start.sh"), str(BUILD), str(rig.port), str(rig.master_port)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    if out.returncode != 0:
        subprocess.run([str(RIG_SRC / "stop.sh"), str(BUILD)], check=False)
        pytest.fail(f"the ROS rig did not start: {out.stderr.strip()}")
    try:
        yield rig
    finally:
        subprocess.run([str(RIG_SRC / "stop.sh"), str(BUILD)], check=False, timeout=30)


@dataclasses.dataclass
class SimRobot:
    """The ``uvbot sim-robot --ros`` subprocess and its JSON event lines."""

    proc: subprocess.Popen[bytes]
    log: Path

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The events printed so far (only ``kind`` when given)."""
        out = []
        for line in self.log.read_text().splitlines():
            if line.startswith("{"):
                e = json.loads(line)
                if kind is None or e["event"] == kind:
                    out.append(e)
        return out

    def stop(self) -> None:
        """End the node (its process group)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)


def start_sim_robot(tmp: Path, *options: str) -> SimRobot:
    """Run the simulated Fetch on ROS with ``options`` and wait for its "ready" event."""
    log = tmp / "sim_robot.log"
    cmd = f"{_ros_env()}; exec {sys.executable} -m app.cli sim-robot --ros {' '.join(options)}"
    with open(log, "wb") as f:
        proc = subprocess.Popen(["bash", "-c", cmd], stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                cwd=ROOT, start_new_session=True)  # fmt: skip
    robot = SimRobot(proc=proc, log=log)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if robot.events("ready"):
            return robot
        if proc.poll() is not None:
            raise RuntimeError(f"the simulated Fetch ended: {log.read_text()[-2000:]}")
        time.sleep(0.1)
    robot.stop()
    raise RuntimeError(f"the simulated Fetch did not start: {log.read_text()[-2000:]}")
