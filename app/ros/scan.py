"""The scan from the robot: head to each pan, one PointCloud2 per pose, decoded with numpy, brought into the world."""

from __future__ import annotations

import base64
import dataclasses
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from app.exceptions import RobotFaultError
from app.ros.bridge import RosBridge, stamp_s, to_stamp
from app.ros.profile import RobotProfile
from app.ros.state import RobotMonitor
from app.world.cloud import Cloud

FloatArray = npt.NDArray[np.float64]

POINTFIELD_DTYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""sensor_msgs/PointField datatype → numpy type code (INT8 … FLOAT64)."""
XYZRGB_POINT_STEP = 32
"""Bytes per point of the Fetch's XYZRGB cloud: x, y, z float32 at 0, 4, 8; rgb (packed in a float32) at 16."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class DecodedCloud:
    """The finite points of one PointCloud2, in its own frame."""

    points_m: FloatArray
    """Shape (N, 3) [m], NaN points dropped."""
    colors_rgb: npt.NDArray[np.uint8] | None
    """Shape (N, 3) when the cloud has an rgb (or rgba) field."""
    frame_id: str
    stamp_s: float


def decode_pointcloud2(msg: dict[str, Any]) -> DecodedCloud:
    """A sensor_msgs/PointCloud2 as rosbridge sends it (JSON, ``data`` base64) → its finite points and colours.

    The layout comes from the message: ``fields`` (name, offset, datatype), ``point_step``, ``row_step``
    (rows may be padded), ``is_bigendian``.

    Raises:
        RobotFaultError: the cloud has no x, y, z fields or its data is shorter than its layout.
    """
    fields = {f["name"]: f for f in msg["fields"]}
    if not {"x", "y", "z"} <= fields.keys():
        raise RobotFaultError(f"the cloud has no x, y, z fields (it has {sorted(fields)})")
    height, width = int(msg["height"]), int(msg["width"])
    step, row_step = int(msg["point_step"]), int(msg["row_step"])
    raw = msg["data"]
    data = base64.b64decode(raw) if isinstance(raw, str) else bytes(bytearray(raw))
    if len(data) < height * row_step or row_step < width * step:
        raise RobotFaultError(
            f"the cloud's data holds {len(data)} bytes; its layout needs {height} rows × {row_step} bytes"
            f" with {width} points of {step} bytes"
        )
    order = ">" if msg.get("is_bigendian", False) else "<"
    rows = np.frombuffer(data, dtype=np.uint8, count=height * row_step).reshape(height, row_step)
    packed = np.ascontiguousarray(rows[:, : width * step]).reshape(-1)

    def column(name: str, code: str | None = None) -> np.ndarray:
        f = fields[name]
        dt = np.dtype(order + (code or POINTFIELD_DTYPES[int(f["datatype"])]))
        return np.ndarray(shape=(height * width,), dtype=dt, buffer=packed, offset=int(f["offset"]), strides=(step,))

    pts = np.column_stack([column(c).astype(np.float64) for c in "xyz"])
    ok = np.all(np.isfinite(pts), axis=1)
    colors = None
    rgb_name = "rgb" if "rgb" in fields else ("rgba" if "rgba" in fields else None)
    if rgb_name is not None:
        packed_rgb = column(rgb_name, "u4")  # the float32 field holds 0x00RRGGBB bit for bit
        colors = np.column_stack([(packed_rgb >> s) & 0xFF for s in (16, 8, 0)]).astype(np.uint8)[ok]
    header = msg.get("header", {})
    return DecodedCloud(
        points_m=pts[ok], colors_rgb=colors, frame_id=str(header.get("frame_id", "")),
        stamp_s=stamp_s(header["stamp"]) if "stamp" in header else 0.0,
    )  # fmt: skip


def encode_xyzrgb(points_m: npt.ArrayLike, colors_rgb: npt.ArrayLike) -> tuple[bytes, list[dict[str, int | str]]]:
    """An organized (H, W, 3) cloud (NaN where missing) and its colours → PointCloud2 data and fields (little endian).

    The layout of the Fetch's head camera: point_step 32, row_step 32·W.
    """
    p = np.asarray(points_m, dtype=np.float32)
    c = np.asarray(colors_rgb, dtype=np.uint8)
    h, w = p.shape[:2]
    buf = np.zeros((h, w, XYZRGB_POINT_STEP), dtype=np.uint8)
    buf[..., 0:12] = p.reshape(h, w, 3).view(np.uint8).reshape(h, w, 12)
    rgb = (c[..., 0].astype(np.uint32) << 16) | (c[..., 1].astype(np.uint32) << 8) | c[..., 2].astype(np.uint32)
    buf[..., 16:20] = rgb.astype("<u4").view(np.uint8).reshape(h, w, 4)
    fields: list[dict[str, int | str]] = [
        {"name": n, "offset": o, "datatype": 7, "count": 1} for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))
    ]
    return buf.tobytes(), fields


@dataclasses.dataclass(frozen=True, kw_only=True)
class RosScan:
    """The merged cloud of a head scan, in the world frame (= the base at the scan's start)."""

    cloud: Cloud
    Ts_world_camera: FloatArray
    """Camera poses of the views, shape (V, 4, 4)."""
    T_odom_world: FloatArray
    """Where the world frame sits in /odom (the base's odometry at the scan's start), shape (4, 4)."""


def take_cloud(bridge: RosBridge, profile: RobotProfile, *, after_s: float, timeout_s: float = 10.0) -> dict[str, Any]:
    """The first head-camera cloud stamped after robot time ``after_s`` (the raw rosbridge message).

    Raises:
        RobotFaultError: none arrived in time.
    """
    got: list[dict[str, Any]] = []
    done = threading.Event()

    def on_cloud(msg: dict[str, Any]) -> None:
        if not done.is_set() and stamp_s(msg["header"]["stamp"]) >= after_s:
            got.append(msg)
            done.set()

    bridge.subscribe(profile.head_camera, "sensor_msgs/PointCloud2", on_cloud, queue_length=1)
    try:
        if not done.wait(timeout_s):
            raise RobotFaultError(f"no cloud on {profile.head_camera} within {timeout_s:.0f} s")
    finally:
        bridge.unsubscribe(profile.head_camera, "sensor_msgs/PointCloud2", on_cloud)
    return got[0]


def scan_from_robot(bridge: RosBridge, profile: RobotProfile, monitor: RobotMonitor, kin: Any) -> RosScan:
    """Point the head left, ahead, right (the profile's pans), take one cloud per pose, merge them in the world frame.

    Each cloud goes from its frame to base_link by our URDF's forward kinematics of the torso and head joints
    measured at the cloud's stamp, and to the world by the odometry then (world = the base at the scan's start).

    Raises:
        RobotFaultError: the robot does not answer, a head goal fails, or a cloud does not arrive.
    """
    problem = monitor.wait_ready(profile.connect_timeout_s)
    if problem is not None:
        raise RobotFaultError(problem)
    assert monitor.odom is not None
    T_odom_world = monitor.odom.T_odom_base()
    T_world_odom = np.linalg.inv(T_odom_world)
    clouds, colors, Ts = [], [], []
    for pan in profile.scan_pans_rad:
        move_head(bridge, profile, pan, profile.scan_tilt_rad)
        time.sleep(profile.head_settle_s)
        msg = take_cloud(bridge, profile, after_s=monitor.robot_now())
        cloud = decode_pointcloud2(msg)
        joints, odom = monitor.joints_at(cloud.stamp_s), monitor.odom_at(cloud.stamp_s)
        if joints is None or odom is None:
            raise RobotFaultError("no joint state or odometry near the cloud's stamp")
        head = joints.head_pan_tilt_rad
        if not np.all(np.isfinite(head)):
            raise RobotFaultError(f"the joint states carry no {list(profile.head_joints)}: cannot place the cloud")
        T_base_cam = kin.fk(joints.q, cloud.frame_id or "head_camera_rgb_optical_frame", head_pan_tilt_rad=head)
        T_world_cam = T_world_odom @ odom.T_odom_base(cloud.stamp_s) @ T_base_cam
        clouds.append(cloud.points_m @ T_world_cam[:3, :3].T + T_world_cam[:3, 3])
        grey = np.full(cloud.points_m.shape, 160, np.uint8)
        colors.append(cloud.colors_rgb if cloud.colors_rgb is not None else grey)
        Ts.append(T_world_cam)
    merged = Cloud(points_m=np.concatenate(clouds), colors_rgb=np.concatenate(colors), frame="world",
                   source=f"head camera of {bridge.url}")  # fmt: skip
    return RosScan(cloud=merged, Ts_world_camera=np.array(Ts), T_odom_world=T_odom_world)


def move_head(bridge: RosBridge, profile: RobotProfile, pan_rad: float, tilt_rad: float) -> None:
    """Point the head (FollowJointTrajectory on the head controller) and wait for it.

    Raises:
        RobotFaultError: the goal failed (with the controller's error in plain words) or timed out.
    """
    from roslibpy.ros1.actionlib import Goal

    from app.ros.backend import describe_result

    client = bridge.action_client(profile.head_action, "control_msgs/FollowJointTrajectoryAction")
    try:
        point = {"positions": [pan_rad, tilt_rad], "velocities": [0.0, 0.0], "accelerations": [],
                 "effort": [], "time_from_start": to_stamp(profile.head_move_s)}  # fmt: skip
        msg = {"trajectory": {"header": {"stamp": {"secs": 0, "nsecs": 0}, "frame_id": ""},
                              "joint_names": list(profile.head_joints), "points": [point]},
               "path_tolerance": [], "goal_tolerance": [], "goal_time_tolerance": {"secs": 0, "nsecs": 0}}  # fmt: skip
        goal = Goal(client, msg)
        done = threading.Event()
        goal.on("result", lambda _r: done.set())
        goal.send()
        if not done.wait(profile.head_move_s + 5.0):
            goal.cancel()
            raise RobotFaultError(f"the head did not reach pan {pan_rad:.2f} rad in {profile.head_move_s + 5:.0f} s")
        time.sleep(0.05)  # the status with the final state follows the result
        status = int(goal.status["status"]) if goal.status else -1
        if status != 3:
            raise RobotFaultError(f"the head goal failed: {describe_result(status, goal.result)}")
    finally:
        client.dispose()
