"""The simulated Fetch on ROS 1 (a rospy node): the Fetch's controllers, base, sensors and the lamp node, our physics.

Serves ``arm_with_torso_controller/follow_joint_trajectory`` and ``head_controller/follow_joint_trajectory``
with the Fetch controller's rules (a goal must name exactly the controller's joints, else it is aborted with
INVALID_JOINTS; ``header.stamp`` zero means now), follows ``/cmd_vel`` like the differential-drive base
(acceleration limits, stops 0.25 s after the last command), publishes ``/joint_states`` at 100 Hz split into
subsets as the robot does, ``/odom``, ``/robot_state`` (run-stop from ``/sim/runstop``), the head camera's
cloud of the demo scene, and acts as the lamp node (the same watchdog). The joints move through the project's
simulator physics (app.robot.sim_backend: first-order lag, acceleration limits).

Run with a ROS environment (``uvbot sim-robot --ros``); events are printed as JSON lines on stdout.
"""

# pyright: reportMissingImports=false
# (rospy, actionlib and the ROS messages exist in a ROS environment only: source the rig's or the robot's.)

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.robot.kinematics import HEAD_JOINTS, INITIAL_POSE, PLANNER_JOINTS, FetchKinematics
from app.robot.sim_backend import SimParams, _lagged_step
from app.ros.lamp_node import LampWatchdog
from app.ros.scan import XYZRGB_POINT_STEP, encode_xyzrgb

GRIPPER_JOINTS = ("l_gripper_finger_joint", "r_gripper_finger_joint")
WHEEL_JOINTS = ("l_wheel_joint", "r_wheel_joint")
BASE_TIMEOUT_S = 0.25
"""The Fetch's base controller stops after this long without /cmd_vel [s]."""
BASE_ACCEL = (0.75, 3.0)
"""The base controller's acceleration limits (linear [m/s²], angular [rad/s²]) (robot_controllers' defaults)."""
BASE_SPEED = (1.0, 4.5)
"""Its velocity limits [m/s, rad/s]."""
HEAD_VMAX = np.array([1.57, 1.57])
HEAD_AMAX = np.array([3.0, 3.0])
CLOUD_FRAME = "head_camera_rgb_optical_frame"
INVALID_JOINTS = -2
GOAL_TOLERANCE_VIOLATED = -5


def emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout (the tests read them)."""
    print(json.dumps({"event": event, "wall_s": time.time(), **fields}), flush=True)


class Controller:
    """One FollowJointTrajectory controller: holds the active goal's points; the physics samples its target."""

    def __init__(self, name: str, joints: tuple[str, ...], q0: np.ndarray, node: SimFetchNode) -> None:
        """Serve the action ``name`` for ``joints`` (initial positions q0)."""
        import actionlib
        from control_msgs.msg import FollowJointTrajectoryAction

        self.name, self.joints, self.node = name, joints, node
        self.lock = threading.Lock()
        self.hold = q0.astype(np.float64).copy()
        self.active: tuple[float, np.ndarray, np.ndarray] | None = None
        self.server = actionlib.SimpleActionServer(name, FollowJointTrajectoryAction, self.execute, auto_start=False)
        self.server.start()

    def target(self, now_s: float, q_now: np.ndarray) -> np.ndarray:
        """The commanded positions now: the goal's points interpolated in time, or the held position."""
        with self.lock:
            if self.active is None:
                return self.hold
            start, t, pos = self.active
        tau = now_s - start
        if tau <= 0:
            return self.hold
        if tau >= t[-1]:
            return pos[-1]
        tt = np.concatenate([[0.0], t]) if t[0] > 0 else t
        pp = np.vstack([self.hold, pos]) if t[0] > 0 else pos
        return np.array([np.interp(tau, tt, pp[:, k]) for k in range(pp.shape[1])])

    def execute(self, goal: Any) -> None:
        """The action's execute callback (its own thread): check the joints, run the points, report."""
        import rospy
        from control_msgs.msg import FollowJointTrajectoryResult

        result = FollowJointTrajectoryResult()
        names = tuple(goal.trajectory.joint_names)
        if sorted(names) != sorted(self.joints) or len(names) != len(self.joints):
            result.error_code = INVALID_JOINTS
            result.error_string = "Trajectory goal does not match controlled joints"
            emit("goal", controller=self.name, outcome="aborted", joints=list(names))
            self.server.set_aborted(result, result.error_string)
            return
        pts = goal.trajectory.points
        if not pts:
            self.server.set_succeeded(result)
            return
        order = [names.index(j) for j in self.joints]
        t = np.array([p.time_from_start.to_sec() for p in pts])
        pos = np.array([[p.positions[i] for i in order] for p in pts])
        stamp = goal.trajectory.header.stamp.to_sec()
        start = stamp if stamp > 0 else rospy.Time.now().to_sec()
        q_now = self.node.positions(self)
        with self.lock:
            self.hold = q_now.copy()
            self.active = (start, t, pos)
        emit("goal", controller=self.name, outcome="accepted", points=len(pts), duration_s=float(t[-1]))
        end = start + float(t[-1])
        rate = rospy.Rate(100)
        while not rospy.is_shutdown():
            now = rospy.Time.now().to_sec()
            if self.server.is_preempt_requested():
                self._drop()
                emit("goal", controller=self.name, outcome="preempted")
                self.server.set_preempted(result, "cancelled")
                return
            if self.node.runstopped:
                self._drop()
                result.error_code = GOAL_TOLERANCE_VIOLATED
                result.error_string = "the run-stop was pressed: the motors are off"
                emit("goal", controller=self.name, outcome="aborted", why="runstop")
                self.server.set_aborted(result, result.error_string)
                return
            if now >= end and float(np.max(np.abs(self.node.positions(self) - pos[-1]))) < 0.01:
                with self.lock:
                    self.hold, self.active = pos[-1].copy(), None
                emit("goal", controller=self.name, outcome="succeeded")
                self.server.set_succeeded(result)
                return
            if now >= end + 5.0:
                self._drop()
                result.error_code = GOAL_TOLERANCE_VIOLATED
                result.error_string = "the joints did not reach the goal in time"
                self.server.set_aborted(result, result.error_string)
                return
            rate.sleep()

    def _drop(self) -> None:
        with self.lock:
            self.active = None
            self.hold = self.node.positions(self).copy()


class SimFetchNode:
    """The whole simulated robot: physics loop, publishers, controllers, base, lamp, camera."""

    def __init__(self, args: argparse.Namespace) -> None:
        """Start the node, the action servers, subscribers and publishers."""
        import rospy
        from fetch_driver_msgs.msg import RobotState
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState, PointCloud2
        from std_msgs.msg import Bool

        rospy.init_node("sim_fetch", disable_signals=True)
        self.args = args
        self.kin = FetchKinematics()
        prm = SimParams(controller_lag_s=args.lag)
        self.lag, self.amax, self.vmax = prm.controller_lag_s, prm.acceleration_limits, self.kin.velocity_limit
        self.q, self.v = np.asarray(INITIAL_POSE, dtype=np.float64).copy(), np.zeros(8)
        self.head, self.head_v = np.zeros(2), np.zeros(2)
        self.base = np.zeros(3)  # x, y, yaw in odom
        self.base_v = np.zeros(2)  # v, w
        self.cmd = (0.0, 0.0, -math.inf)
        self.runstopped = False
        self.lamp = LampWatchdog()
        self.lamp_was = False
        self.state_lock = threading.Lock()
        self.pub_joints = rospy.Publisher("/joint_states", JointState, queue_size=10)
        self.pub_odom = rospy.Publisher("/odom", Odometry, queue_size=10)
        self.pub_robot = rospy.Publisher("/robot_state", RobotState, queue_size=1)
        self.pub_lamp = rospy.Publisher("/uv_lamp/state", Bool, queue_size=1, latch=True)
        self.pub_cloud = rospy.Publisher("/head_camera/depth_registered/points", PointCloud2, queue_size=1)
        self.msgs = (JointState, Odometry, RobotState, Bool, PointCloud2)
        rospy.Subscriber("/cmd_vel", Twist, self._on_cmd_vel, queue_size=1)
        rospy.Subscriber("/uv_lamp/command", Bool, self._on_lamp, queue_size=1)
        rospy.Subscriber("/sim/runstop", Bool, self._on_runstop, queue_size=1)
        self.arm = Controller("arm_with_torso_controller/follow_joint_trajectory", PLANNER_JOINTS, self.q, self)
        self.head_ctl = Controller("head_controller/follow_joint_trajectory", HEAD_JOINTS, self.head, self)
        self.demo = None
        if not args.no_camera:
            from app.world.demo_scene import build_demo_scene

            self.demo = build_demo_scene()
            threading.Thread(target=self._camera_loop, name="sim-camera", daemon=True).start()

    def positions(self, controller: Controller) -> np.ndarray:
        """The current positions of a controller's joints."""
        with self.state_lock:
            return (self.q if controller is self.arm else self.head).copy()

    # ---- subscribers --------------------------------------------------------------------------
    def _on_cmd_vel(self, msg: Any) -> None:
        self.cmd = (float(msg.linear.x), float(msg.angular.z), time.monotonic())

    def _on_lamp(self, msg: Any) -> None:
        self.lamp.command(bool(msg.data))
        self._lamp_tick()

    def _on_runstop(self, msg: Any) -> None:
        self.runstopped = bool(msg.data)
        emit("runstop", pressed=self.runstopped)

    def _lamp_tick(self) -> bool:
        on = self.lamp.is_on()
        if on != self.lamp_was:
            self.lamp_was = on
            emit("lamp", on=on)
            self.pub_lamp.publish(self.msgs[3](data=on))
        return on

    # ---- physics and publishing ---------------------------------------------------------------
    def spin(self) -> None:
        """The 100 Hz loop: controllers → lagged joints, Twist → base, publish; until shutdown."""
        import rospy

        dt = 1.0 / self.args.rate
        next_t = time.monotonic()
        tick = 0
        emit("ready")
        while not rospy.is_shutdown():
            now = rospy.Time.now()
            self._step(now.to_sec(), dt)
            self._publish(now, tick)
            tick += 1
            next_t += dt
            delay = next_t - time.monotonic()
            if delay < -0.1:  # far behind (a busy machine): resynchronise instead of bursting
                next_t = time.monotonic()
            time.sleep(max(0.0, delay))

    def _step(self, now_s: float, dt: float) -> None:
        arm_target = self.arm.target(now_s, self.q)
        head_target = self.head_ctl.target(now_s, self.head)
        v_cmd, w_cmd, t_cmd = self.cmd
        if self.runstopped or time.monotonic() - t_cmd > BASE_TIMEOUT_S:
            v_cmd = w_cmd = 0.0
        with self.state_lock:
            if self.runstopped:
                self.v[:] = 0.0
                self.head_v[:] = 0.0
            else:
                self.q, self.v = _lagged_step(self.q, self.v, arm_target, self.vmax, self.amax, self.lag, dt)
                self.head, self.head_v = _lagged_step(self.head, self.head_v, head_target, HEAD_VMAX, HEAD_AMAX,
                                                      0.1, dt)  # fmt: skip
            cmd = np.clip([v_cmd, w_cmd], [-BASE_SPEED[0], -BASE_SPEED[1]], list(BASE_SPEED))
            dv = np.clip(cmd - self.base_v, -np.array(BASE_ACCEL) * dt, np.array(BASE_ACCEL) * dt)
            v_old = self.base_v.copy()
            self.base_v = self.base_v + dv
            v_mid = 0.5 * (v_old + self.base_v)
            yaw_mid = self.base[2] + 0.5 * v_mid[1] * dt
            self.base = self.base + np.array([v_mid[0] * math.cos(yaw_mid) * dt, v_mid[0] * math.sin(yaw_mid) * dt,
                                              v_mid[1] * dt])  # fmt: skip

    def _publish(self, now: Any, tick: int) -> None:
        JointState, Odometry, RobotState, Bool, _ = self.msgs
        with self.state_lock:
            q, head, base, bv = self.q.copy(), self.head.copy(), self.base.copy(), self.base_v.copy()
        values = dict(zip(PLANNER_JOINTS, q, strict=True)) | dict(zip(HEAD_JOINTS, head, strict=True))
        values |= {"bellows_joint": 0.5 * q[0], WHEEL_JOINTS[0]: 0.0, WHEEL_JOINTS[1]: 0.0}
        for group in self._joint_groups(tick):
            msg = JointState()
            msg.header.stamp = now
            msg.name = list(group)
            msg.position = [float(values.get(n, 0.0)) for n in group]
            msg.velocity = [0.0] * len(group)
            msg.effort = [0.0] * len(group)
            self.pub_joints.publish(msg)
        od = Odometry()
        od.header.stamp, od.header.frame_id, od.child_frame_id = now, "odom", "base_link"
        od.pose.pose.position.x, od.pose.pose.position.y = float(base[0]), float(base[1])
        od.pose.pose.orientation.z, od.pose.pose.orientation.w = math.sin(base[2] / 2), math.cos(base[2] / 2)
        od.twist.twist.linear.x, od.twist.twist.angular.z = float(bv[0]), float(bv[1])
        self.pub_odom.publish(od)
        if tick % 10 == 0:
            rs = RobotState()
            rs.header.stamp = now
            rs.ready, rs.runstopped = not self.runstopped, self.runstopped
            self.pub_robot.publish(rs)
            self.pub_lamp.publish(Bool(data=self._lamp_tick()))
        else:
            self._lamp_tick()

    def _joint_groups(self, _tick: int) -> list[tuple[str, ...]]:
        """The joint-state messages of one tick: the driver's (all but the gripper), and the gripper's."""
        body = (*WHEEL_JOINTS, PLANNER_JOINTS[0], "bellows_joint", *HEAD_JOINTS, *PLANNER_JOINTS[1:])
        if self.args.split == "halves":  # the arm's joints in two messages of the same stamp
            return [(*WHEEL_JOINTS, *PLANNER_JOINTS[:4], *HEAD_JOINTS), PLANNER_JOINTS[4:], GRIPPER_JOINTS]
        return [body, GRIPPER_JOINTS]

    # ---- the head camera ----------------------------------------------------------------------
    def _camera_loop(self) -> None:
        """Render the demo scene from the head camera's pose and publish it (≤ 1 Hz, only when subscribed)."""
        import rospy

        from app.geometry import planar_pose
        from app.world.depth_camera import render_depth

        PointCloud2 = self.msgs[4]
        seq = 0
        while not rospy.is_shutdown():
            time.sleep(1.0 / self.args.cloud_rate)
            if self.pub_cloud.get_num_connections() == 0:
                continue
            now = rospy.Time.now()
            with self.state_lock:
                q, head, base = self.q.copy(), self.head.copy(), self.base.copy()
            T_world_cam = planar_pose(*base) @ self.kin.fk(q, CLOUD_FRAME, head_pan_tilt_rad=head)
            frame = render_depth(self.demo, T_world_cam, seed=seq)  # type: ignore[arg-type]
            data, fields = encode_xyzrgb(frame.points_camera_m, frame.colors_rgb)
            msg = PointCloud2()
            msg.header.stamp, msg.header.frame_id = now, CLOUD_FRAME
            h, w = frame.depth_m.shape
            msg.height, msg.width, msg.is_bigendian, msg.is_dense = h, w, False, False
            msg.point_step, msg.row_step = XYZRGB_POINT_STEP, XYZRGB_POINT_STEP * w
            from sensor_msgs.msg import PointField

            msg.fields = [PointField(name=str(f["name"]), offset=int(f["offset"]), datatype=7, count=1) for f in fields]
            msg.data = data
            self.pub_cloud.publish(msg)
            if self.args.dump_clouds:
                ok = np.all(np.isfinite(frame.points_camera_m), axis=-1)
                out = Path(self.args.dump_clouds) / f"cloud_{now.secs}_{now.nsecs:09d}.npy"
                np.save(out, frame.points_camera_m[ok].astype(np.float32))
            emit("cloud", stamp_s=now.to_sec(), points=int(np.isfinite(frame.depth_m).sum()))
            seq += 1


def build_parser() -> argparse.ArgumentParser:
    """The node's options."""
    p = argparse.ArgumentParser(prog="uvbot sim-robot --ros", description=(__doc__ or "").splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The simulated robot's options (shared with ``uvbot sim-robot``)."""
    p.add_argument("--rate", type=float, default=100.0, help="joint-state rate [Hz]")
    p.add_argument("--lag", type=float, default=SimParams().controller_lag_s, help="joint controller lag [s]")
    p.add_argument(
        "--split",
        choices=["fetch", "halves"],
        default="fetch",
        help="joint-state subsets: 'fetch' (driver + gripper), 'halves' (the arm in two messages too)",
    )
    p.add_argument("--no-camera", action="store_true", help="publish no head-camera cloud")
    p.add_argument("--cloud-rate", type=float, default=1.0, help="head-camera cloud rate while subscribed [Hz]")
    p.add_argument("--dump-clouds", default=None, help="folder: save each published cloud's finite points (.npy)")


def main(argv: list[str] | None = None) -> int:
    """Run the node until Ctrl-C or rosmaster shutdown."""
    args = build_parser().parse_args(argv)
    return run(args)


def run(args: argparse.Namespace) -> int:
    """Run the node with parsed options."""
    import rospy

    node = SimFetchNode(args)
    try:
        node.spin()
    except KeyboardInterrupt:
        pass
    finally:
        rospy.signal_shutdown("done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
