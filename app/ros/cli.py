"""`uvbot robot check` (what a robot on ROS reports) and `uvbot sim-robot --ros`; the --robot options of plan/serve."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from app.exceptions import InputError

ROBOT_HELP = "'sim' (the simulated Fetch, default) or ws://HOST:PORT (rosbridge on a robot)"


def add_robot_args(p: argparse.ArgumentParser) -> None:
    """--robot and --robot-profile on a subcommand."""
    p.add_argument("--robot", default="sim", help=ROBOT_HELP)
    p.add_argument(
        "--robot-profile", default=None, help="robot profile TOML (default: assets/robot_profiles/fetch_ros1.toml)"
    )


def add_robot_parsers(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``robot check`` and ``sim-robot`` to a ``uvbot`` parser."""
    r = subparsers.add_parser("robot", help="check the connection to a robot on ROS")
    rsub = r.add_subparsers(dest="robot_command", required=True)
    c = rsub.add_parser("check", help="what is connected: topics, actions, joint-state rate, run-stop, lamp")
    add_robot_args(c)
    c.add_argument("--seconds", type=float, default=2.0, help="measure the joint-state rate this long [s]")
    c.add_argument("--json", action="store_true", help="print JSON")
    s = subparsers.add_parser("sim-robot", help="run the simulated Fetch (with --ros: a ROS 1 node for rosbridge)")
    s.add_argument("--ros", action="store_true", required=True, help="as a rospy node (source the ROS environment)")
    from app.ros.sim_robot import add_arguments

    add_arguments(s)


def run_robot_command(args: argparse.Namespace) -> int:
    """Run ``robot check`` or ``sim-robot``; the exit code."""
    if args.command == "sim-robot":
        try:
            import rospy  # noqa: F401  # pyright: ignore[reportMissingImports]
        except ImportError:
            raise InputError(
                "uvbot sim-robot --ros needs rospy and the message packages: source the ROS environment first"
                " (on this machine: `source BUILD_DIR/env.sh; source BUILD_DIR/master.sh`, see docs/ros.md)"
            ) from None
        from app.ros.sim_robot import run

        return run(args)
    report = check_robot(args.robot, profile_path=args.robot_profile, seconds=args.seconds)
    print(json.dumps(report, indent=2) if args.json else _check_text(report))
    return 0 if report["ok"] else 1


def check_robot(url: str, *, profile_path: str | None = None, seconds: float = 2.0) -> dict[str, Any]:
    """Connect, listen ``seconds`` and say what the robot has: topics and actions of the profile, rates, states."""
    from app.ros.bridge import RosBridge
    from app.ros.profile import load_profile
    from app.ros.state import RobotMonitor

    if url == "sim":
        raise InputError("robot check talks to a robot on ROS: give --robot ws://HOST:PORT")
    profile = load_profile(profile_path)
    bridge = RosBridge(url, timeout_s=profile.connect_timeout_s)
    try:
        monitor = RobotMonitor(bridge, profile)
        problem = monitor.wait_ready(profile.connect_timeout_s)
        time.sleep(seconds)
        types = bridge.topic_types()
        wanted = {
            profile.joint_states: "sensor_msgs/JointState",
            profile.odom: "nav_msgs/Odometry",
            profile.robot_state: "fetch_driver_msgs/RobotState",
            profile.cmd_vel: "geometry_msgs/Twist",
            profile.lamp_command: "std_msgs/Bool",
            profile.lamp_state: "std_msgs/Bool",
            profile.head_camera: "sensor_msgs/PointCloud2",
            "/" + profile.arm_action.strip("/") + "/status": "actionlib_msgs/GoalStatusArray",
            "/" + profile.head_action.strip("/") + "/status": "actionlib_msgs/GoalStatusArray",
        }
        topics = {name: {"expected": t, "found": types.get("/" + name.strip("/"))} for name, t in wanted.items()}
        ours = (profile.cmd_vel, profile.lamp_command)  # the app publishes these: nobody else may have yet
        missing = [n for n, v in topics.items() if v["found"] is None and n not in ours]
        rate = monitor.joint_rate_hz(window_s=seconds)
        latest = monitor.latest
        ok = problem is None and not missing and monitor.runstopped is not True
        return {
            "robot": url,
            "profile": profile.name,
            "ok": ok,
            "problem": problem,
            "joint_state_rate_hz": round(rate, 1),
            "joints": None if latest is None else dict(zip(profile.arm_joints, map(float, latest.q), strict=True)),
            "runstopped": monitor.runstopped,
            "lamp_on": monitor.lamp_on,
            "odom_xy_yaw": None if monitor.odom is None else [monitor.odom.x_m, monitor.odom.y_m, monitor.odom.yaw_rad],
            "topics": topics,
            "missing": missing,
        }
    finally:
        bridge.close()


def _check_text(r: dict[str, Any]) -> str:
    lines = [f"robot          {r['robot']} ({r['profile']}): {'OK' if r['ok'] else 'NOT READY'}"]
    if r["problem"]:
        lines.append(f"problem        {r['problem']}")
    lines.append(f"joint states   {r['joint_state_rate_hz']:.1f} Hz")
    runstop = "PRESSED" if r["runstopped"] else ("released" if r["runstopped"] is False else "?")
    lines.append(f"run-stop       {runstop}")
    lines.append(f"lamp           {'on' if r['lamp_on'] else ('off' if r['lamp_on'] is False else 'no lamp node')}")
    for name, t in r["topics"].items():
        lines.append(f"  {name:<48} {t['found'] or 'MISSING'}")
    return "\n".join(lines)
