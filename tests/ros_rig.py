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


def _ros_env(run_dir: Path) -> str:
    return f"source {BUILD}/env.sh; source {run_dir}/master.sh"


@dataclasses.dataclass
class RosRig:
    """A running roscore + rosbridge_server."""

    port: int
    master_port: int
    run_dir: Path
    """This session's master.sh, pid files and logs (the built rig in BUILD is shared, read-only)."""
    children: list[subprocess.Popen[bytes]] = dataclasses.field(default_factory=list)
    """Processes started here (a restarted bridge), reaped at the end."""

    @property
    def url(self) -> str:
        """The websocket of rosbridge."""
        return f"ws://127.0.0.1:{self.port}"

    def kill_bridge(self) -> None:
        """End rosbridge_server (its process group), as a crash or a cut cable would."""
        pid = int((self.run_dir / "rosbridge.pid").read_text())
        os.killpg(pid, signal.SIGKILL)
        (self.run_dir / "rosbridge.pid").unlink()

    def restart_bridge(self) -> None:
        """Start rosbridge_server again on the same port (as start.sh does) and wait until it answers."""
        script = RIG_SRC / "src" / "rosbridge_server" / "scripts" / "rosbridge_websocket.py"
        cmd = f"{_ros_env(self.run_dir)}; exec /usr/bin/python3 {script} _port:={self.port} _address:=127.0.0.1"
        with open(self.run_dir / "rosbridge.log", "ab") as log:
            proc = subprocess.Popen(["bash", "-c", cmd], stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                                    start_new_session=True)  # fmt: skip
        self.children.append(proc)
        (self.run_dir / "rosbridge.pid").write_text(str(proc.pid))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError(f"rosbridge did not come back: {self.run_dir / 'rosbridge.log'}")


@pytest.fixture(scope="session")
def ros_rig(shared_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosRig]:
    """A real roscore + rosbridge_server on free ports (skipped with the reason when the rig is absent).

    It reads ../shared (the rig), so it takes the shared_dir fixture: its tests carry the ``shared`` marker.
    """
    if not (RIG_SRC / "start.sh").is_file():
        pytest.skip(f"the ROS test rig {RIG_SRC} is absent (users don't have ../shared; CI does)")
    if not (BUILD / "env.sh").is_file():
        pytest.skip(f"the ROS rig is not built: run `{RIG_SRC}/setup.sh {BUILD}` as root (.ci/run does)")
    rig = start_rig(tmp_path_factory.mktemp("ros_rig"))
    try:
        yield rig
    finally:
        stop_rig(rig)


def start_rig(run_dir: Path) -> RosRig:
    """Start roscore + rosbridge on free ports with ``run_dir`` for this rig's master.sh, pid files and logs.

    start.sh writes those into the folder it is given: one folder per rig, so that sessions running at once
    (other checkouts, CI jobs, a benchmark) never end each other's rig.

    Raises:
        RuntimeError: the rig did not start (start.sh's message).
    """
    (run_dir / "env.sh").symlink_to(BUILD / "env.sh")
    rig = RosRig(port=_free_port(), master_port=_free_port(), run_dir=run_dir)
    out = subprocess.run([str(RIG_SRC / "start.sh"), str(run_dir), str(rig.port), str(rig.master_port)],
                         capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    if out.returncode != 0:
        subprocess.run([str(RIG_SRC / "stop.sh"), str(run_dir)], check=False)
        raise RuntimeError(f"the ROS rig did not start: {out.stderr.strip()}")
    return rig


def stop_rig(rig: RosRig) -> None:
    """End the rig's processes (stop.sh) and reap the ones started here."""
    subprocess.run([str(RIG_SRC / "stop.sh"), str(rig.run_dir)], check=False, timeout=30)
    for proc in rig.children:
        proc.wait(timeout=10)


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


def start_sim_robot(rig: RosRig, tmp: Path, *options: str) -> SimRobot:
    """Run the simulated Fetch on ROS with ``options`` on the rig and wait for its "ready" event."""
    log = tmp / "sim_robot.log"
    cmd = f"{_ros_env(rig.run_dir)}; exec {sys.executable} -m app.cli sim-robot --ros {' '.join(options)}"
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
