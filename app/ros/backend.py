"""The Fetch on ROS 1 as a robot backend: one arm goal, a closed-loop /cmd_vel stream, the lamp, measured states.

A run goes: wait for joint states and odometry → (if the robot is elsewhere) move to the job's start from
the *measured* pose → the job: the arm's FollowJointTrajectory goal stamped a moment ahead of the robot's
clock, the base's Twist stream (≥ 10 Hz, closed-loop on /odom along the planned base path) and the lamp's
Bool stream (≥ 5 Hz while on) all timed from that stamp. Every complete joint state becomes a measured
state (joints by name, the base from /odom at its stamp, the lamp from /uv_lamp/state). Stop, the run-stop,
a failed goal, lost joint states or a lost connection end the run: goal cancelled, zero Twist, lamp off.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from app.exceptions import RobotFaultError
from app.robot.backend import MeasuredState, RunOutcome, StateCallback
from app.robot.kinematics import FetchKinematics
from app.robot.trajectory import JointTrajectory
from app.ros.base_tracker import BaseTracker
from app.ros.bridge import RosBridge, to_stamp
from app.ros.profile import RobotProfile, load_profile
from app.ros.state import JointSample, RobotMonitor

FloatArray = npt.NDArray[np.float64]

GOAL_STATUS = {0: "pending", 1: "active", 2: "preempted", 3: "succeeded", 4: "aborted", 5: "rejected",
               6: "preempting", 7: "recalling", 8: "recalled", 9: "lost"}  # fmt: skip
"""actionlib_msgs/GoalStatus."""
TERMINAL = {2, 3, 4, 5, 8, 9}
ERROR_CODES = {0: "successful", -1: "invalid goal", -2: "invalid joints", -3: "old header timestamp",
               -4: "path tolerance violated", -5: "goal tolerance violated"}  # fmt: skip
"""control_msgs/FollowJointTrajectoryResult error codes."""
FINISH_GRACE_S = 10.0
"""After the trajectory's end the arm's goal has this long to succeed [s]."""


def describe_result(status: int, result: dict[str, Any] | None) -> str:
    """A goal's end in plain words: "the controller aborted the goal: invalid joints (-2): <its text>"."""
    words = GOAL_STATUS.get(status, f"status {status}")
    text = f"the controller {words} the goal" if status in (2, 4, 5, 8) else f"the goal ended {words}"
    if result:
        code = int(result.get("error_code", 0))
        detail = str(result.get("error_string", "")).strip()
        if code != 0 or detail:
            text += f": {ERROR_CODES.get(code, 'error')} ({code})" + (f": {detail}" if detail else "")
    return text


def goal_message(trajectory: JointTrajectory, joint_names: tuple[str, ...], start_s: float) -> dict[str, Any]:
    """A control_msgs/FollowJointTrajectoryGoal of every sample (``time_from_start`` secs/nsecs) at ``start_s``."""
    t = trajectory.times_s - trajectory.times_s[0]
    points = [
        {"positions": [float(v) for v in q], "velocities": [float(v) for v in qd], "accelerations": [], "effort": [],
         "time_from_start": to_stamp(float(tk))}
        for tk, q, qd in zip(t, trajectory.q, trajectory.qd, strict=True)
    ]  # fmt: skip
    return {
        "trajectory": {"header": {"stamp": to_stamp(start_s), "frame_id": ""}, "joint_names": list(joint_names),
                       "points": points},
        "path_tolerance": [], "goal_tolerance": [], "goal_time_tolerance": to_stamp(1.0),
    }  # fmt: skip


class RosFetch:
    """A Fetch (or the simulated Fetch on ROS) through rosbridge; implements :class:`app.robot.backend.RobotBackend`."""

    paced = True

    def __init__(
        self,
        url: str,
        *,
        profile: RobotProfile | None = None,
        kin: FetchKinematics | None = None,
        T_odom_world: npt.ArrayLike | None = None,
    ) -> None:
        """Connect to rosbridge at ``url`` (ws://HOST:PORT) and start listening to the robot.

        Args:
            url: rosbridge's websocket.
            profile: Topics, actions and limits (default: the Fetch on ROS 1).
            kin: Kinematics (velocity limits of the move to the job's start).
            T_odom_world: Where the world frame (the base at the scan) sits in /odom, shape (4, 4); None: the
                base's pose when the first run starts.

        Raises:
            RobotFaultError: nothing answers at ``url``.
        """
        self.profile = profile or load_profile()
        self.name = url
        self.kin = kin or FetchKinematics()
        self.bridge = RosBridge(url, timeout_s=self.profile.connect_timeout_s)
        self.monitor = RobotMonitor(self.bridge, self.profile)
        self.T_odom_world = None if T_odom_world is None else np.asarray(T_odom_world, dtype=np.float64)
        self._arm: Any = None
        self._stop = threading.Event()
        self.job_start_stamp_s: float | None = None
        """The last job's start on the robot's clock (its goal's header.stamp; measured t_s count from it) [s]."""

    @property
    def controller_lag_s(self) -> float:
        """The arm controller's lag from the profile [s]."""
        return self.profile.controller_lag_s

    def stop(self) -> None:
        """Stop now: the running run_job cancels the goal, zeroes the base and switches the lamp off."""
        self._stop.set()

    def close(self) -> None:
        """Close the connection."""
        self.monitor.close()
        self.bridge.close()

    # ---- the run ------------------------------------------------------------------------------
    def run_job(self, trajectory: JointTrajectory, *, on_state: StateCallback) -> RunOutcome:
        """Run the job from the robot's measured state (blocking); see the module docstring."""
        self._stop.clear()
        prm = self.profile
        if not self.bridge.wait_connected(prm.connect_timeout_s):
            return _failed(f"not connected to the robot at {self.name}")
        problem = self.monitor.wait_ready(prm.connect_timeout_s)
        if problem is not None:
            return _failed(problem)
        if self.monitor.runstopped:
            return _failed("the run-stop is pressed: release it, then run again")
        notes: list[str] = []
        if self.T_odom_world is None:
            assert self.monitor.odom is not None
            self.T_odom_world = self.monitor.odom.T_odom_base()
            notes.append("world frame: the base's odometry at the run's start (no scan from this robot)")
        try:
            if self._arm is None:
                self._arm = self.bridge.action_client(prm.arm_action, "control_msgs/FollowJointTrajectoryAction")
        except RobotFaultError as exc:
            return _failed(str(exc))
        approach = self._approach(trajectory)
        if approach is not None:
            res = self._follow(approach, on_state=None)
            if res.stopped:
                return RunOutcome(duration_s=0.0, completed_fraction=0.0, stopped=True,
                                  fault=None if res.fault is None else f"moving to the job's start: {res.fault}",
                                  notes=(*notes, "stopped while moving to the job's start"))  # fmt: skip
            notes.append(f"moved from the measured pose to the job's start in {approach.duration_s:.1f} s")
        res = self._follow(trajectory, on_state=on_state)
        return RunOutcome(duration_s=res.duration_s, completed_fraction=res.completed_fraction, stopped=res.stopped,
                          fault=res.fault, notes=(*notes, *res.notes))  # fmt: skip

    def measured_pose(self) -> tuple[FloatArray, FloatArray]:
        """The latest measured planner joints (8,) and base pose in the world (4, 4)."""
        assert self.monitor.latest is not None
        assert self.monitor.odom is not None
        assert self.T_odom_world is not None
        T_world_base = np.linalg.inv(self.T_odom_world) @ self.monitor.odom.T_odom_base()
        return self.monitor.latest.q.copy(), T_world_base

    def _approach(self, trajectory: JointTrajectory) -> JointTrajectory | None:
        """The move from the measured pose to the job's first: the arm there, or tucked for the base's drive.

        When the base must move, the arm tucks (as the plan does between base poses), the base turns, drives and
        turns to the job's start, and the arm goes out to the job's first pose; the lamp stays off.
        """
        from app.geometry import wrap_angle, xy_yaw
        from app.robot.kinematics import TUCK_POSE
        from app.robot.transfers import base_drive, transfer

        q, T = self.measured_pose()
        q0, T0 = trajectory.q[0], trajectory.Ts_world_base[0]
        (x, y, yaw), (x0, y0, yaw0) = xy_yaw(T), xy_yaw(T0)
        arm_far = float(np.max(np.abs(q - q0))) > 0.01
        base_far = (
            math.hypot(x0 - x, y0 - y) > self.profile.position_tolerance_m
            or abs(wrap_angle(yaw0 - yaw)) > self.profile.yaw_tolerance_rad
        )
        if not (arm_far or base_far):
            return None
        vlim = 0.5 * self.kin.velocity_limit
        if not base_far:
            return transfer(q, q0, T, velocity_limit=vlim, part_index=-1)
        tuck = np.asarray(TUCK_POSE, dtype=np.float64)
        parts = [transfer(q, tuck, T, velocity_limit=vlim, part_index=-1), base_drive(tuck, T, T0),
                 transfer(tuck, q0, T0, velocity_limit=vlim, part_index=-1)]  # fmt: skip
        return JointTrajectory.concatenate(parts)  # type: ignore[arg-type]

    def _follow(self, trajectory: JointTrajectory, *, on_state: StateCallback | None) -> RunOutcome:
        """Run one timed trajectory: the arm goal, the base and lamp streams, the measured states; then clean up."""
        from roslibpy.ros1.actionlib import Goal

        prm, mon = self.profile, self.monitor
        assert self.T_odom_world is not None
        T_world_odom = np.linalg.inv(self.T_odom_world).astype(np.float64)
        duration = trajectory.duration_s
        t0 = mon.robot_now() + prm.arm_start_delay_s
        if on_state is not None:
            self.job_start_stamp_s = t0
        states: queue.Queue[MeasuredState | None] = queue.Queue()
        last = {"t": -math.inf, "first": math.nan, "n": 0.0}

        def listen(sample: JointSample) -> None:
            t = sample.stamp_s - t0
            if t < -1e-3 or t <= last["t"] or mon.odom is None:
                return
            last["t"] = t
            last["n"] += 1
            if math.isnan(last["first"]):
                last["first"] = t
            T_wb = T_world_odom @ mon.odom.T_odom_base(sample.stamp_s)
            states.put(MeasuredState(t_s=t, q=sample.q, T_world_base=T_wb, lamp_on=bool(mon.lamp_on)))

        failed: list[BaseException] = []  # what on_state raised (the job layer's own stop, a fault): re-raised here
        consumer = threading.Thread(target=_consume, args=(states, on_state, failed, self._stop),
                                    name="uvbot-ros-states", daemon=True)  # fmt: skip
        consumer.start()
        mon.add_listener(listen)
        goal = Goal(self._arm, goal_message(trajectory, prm.arm_joints, t0))
        goal.send()
        tracker = BaseTracker(trajectory, lag_s=self.controller_lag_s if on_state is not None else 0.0,
                              max_linear_m_per_s=prm.max_linear_m_per_s,
                              max_angular_rad_per_s=prm.max_angular_rad_per_s,
                              position_tolerance_m=prm.position_tolerance_m,
                              yaw_tolerance_rad=prm.yaw_tolerance_rad)  # fmt: skip
        try:
            fault, stopped = self._stream(trajectory, goal, tracker, t0, T_world_odom)
        finally:
            self._halt(goal)
            mon.remove_listener(listen)
            states.put(None)
            consumer.join(timeout=30.0)
        if failed:
            raise failed[0]
        t_last = last["t"] if math.isfinite(last["t"]) else 0.0
        first = last["first"] if math.isfinite(last["first"]) else t_last
        n = int(last["n"])
        rate = f" ({(n - 1) / (t_last - first):.1f} Hz)" if n > 1 and t_last > first else ""
        return RunOutcome(
            duration_s=float(t_last - first),
            completed_fraction=float(np.clip(t_last / duration, 0.0, 1.0)) if duration > 0 else 1.0,
            stopped=stopped,
            fault=fault,
            notes=(f"executed on {self.name} ({prm.name}): {n} measured joint states{rate} from"
                   f" {prm.joint_states} and {prm.odom}, the lamp from {prm.lamp_state}",)
            if on_state is not None else (),
        )  # fmt: skip

    def _stream(
        self, trajectory: JointTrajectory, goal: Any, tracker: BaseTracker, t0: float, T_world_odom: FloatArray
    ) -> tuple[str | None, bool]:
        """The run's loop at the profile's rate: checks, Twist, lamp; returns (fault, stopped early)."""
        mon = self.monitor
        duration = trajectory.duration_s
        lamp_times, lamp_on = trajectory.times_s - trajectory.times_s[0], trajectory.lamp_on
        period = 1.0 / self.profile.rate_hz
        next_tick = time.monotonic()
        while True:
            t = mon.robot_now() - t0
            fault = self._check(goal, t, t0)
            if fault is not None or self._stop.is_set():
                return fault, True
            status = int(goal.status["status"]) if goal.status else 0
            assert mon.odom is not None
            T_wb = T_world_odom @ mon.odom.T_odom_base(mon.robot_now())
            self._twist(*tracker.command(t, T_wb))
            # The lamp's command leads by one period: it is sent at most that late.
            k = int(np.searchsorted(lamp_times, t + period, side="right")) - 1
            self._lamp(bool(0 <= k < lamp_on.size - 1 and lamp_on[k]) and t + period >= 0)
            if t >= duration and status == 3 and tracker.settled(T_wb):
                return None, False
            if t >= duration + FINISH_GRACE_S:
                return (f"the arm's goal did not finish within {FINISH_GRACE_S:.0f} s of the trajectory's end"
                        f" ({GOAL_STATUS.get(status, status)})"), True  # fmt: skip
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))

    def _check(self, goal: Any, t: float, t0: float) -> str | None:
        """What ends the run now, in plain words (None: carry on)."""
        mon, prm = self.monitor, self.profile
        if not self.bridge.connected:
            return (
                f"the connection to {self.name} was lost {max(t, 0.0):.1f} s into the motion; the robot's lamp"
                " node switches the lamp off 0.5 s after the last command and the base stops after 0.25 s"
            )
        if mon.runstopped:
            return f"the run-stop was pressed {max(t, 0.0):.1f} s into the motion"
        latest = mon.latest
        if latest is None or time.time() - latest.received_s > prm.joint_state_timeout_s:
            return (f"no joint state on {prm.joint_states} for {prm.joint_state_timeout_s:.1f} s"
                    f" ({max(t, 0.0):.1f} s into the motion)")  # fmt: skip
        status = int(goal.status["status"]) if goal.status else 0
        if status in TERMINAL and status != 3:
            return describe_result(status, goal.result)
        return None

    def _twist(self, v_m_per_s: float, w_rad_per_s: float) -> None:
        self.bridge.publish(self.profile.cmd_vel, "geometry_msgs/Twist",
                            {"linear": {"x": v_m_per_s, "y": 0.0, "z": 0.0},
                             "angular": {"x": 0.0, "y": 0.0, "z": w_rad_per_s}})  # fmt: skip

    def _lamp(self, on: bool) -> None:
        self.bridge.publish(self.profile.lamp_command, "std_msgs/Bool", {"data": on})

    def _halt(self, goal: Any) -> None:
        """Cancel the goal (unless it succeeded), zero the base, lamp off (when the connection is up)."""
        if not self.bridge.connected:
            return
        status = int(goal.status["status"]) if goal.status else 0
        if status not in TERMINAL:
            goal.cancel()
        for _ in range(3):
            self._twist(0.0, 0.0)
            self._lamp(False)
            time.sleep(0.02)


def _consume(
    states: queue.Queue[MeasuredState | None],
    on_state: StateCallback | None,
    failed: list[BaseException],
    stop: threading.Event,
) -> None:
    """Hand the measured states on outside roslibpy's thread (the dose accumulates here).

    What on_state raises stops the run (as it would the simulator's) and is kept in ``failed``; later states
    are dropped.
    """
    while True:
        s = states.get()
        if s is None:
            return
        if on_state is not None and not failed:
            try:
                on_state(s)
            except BaseException as exc:
                failed.append(exc)
                stop.set()


def _failed(fault: str) -> RunOutcome:
    return RunOutcome(duration_s=0.0, completed_fraction=0.0, stopped=True, fault=fault)
