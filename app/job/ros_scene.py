"""The robot a job runs on (the simulator or a Fetch on ROS), and the scene from its head camera (``--scene ros``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.exceptions import InputError
from app.job.scene import Scene, load_scene

if TYPE_CHECKING:
    from app.job.interlocks import AreaMonitor
    from app.ros.backend import RosFetch
    from app.ros.presence import RosAreaWatch


def robot_backend(robot: str = "sim", profile_path: str | None = None) -> RosFetch | None:
    """``sim`` → None (the job's default simulated Fetch); ``ws://HOST:PORT`` → the Fetch on ROS there.

    Raises:
        InputError: another address; RobotFaultError: nothing answers there.
    """
    if robot == "sim":
        if profile_path is not None:
            raise InputError("--robot-profile applies to a robot on ROS: add --robot ws://HOST:PORT")
        return None
    if not robot.startswith("ws://"):
        raise InputError(f"--robot {robot!r}: use 'sim' or ws://HOST:PORT (rosbridge's websocket on the robot)")
    from app.robot.fetch import kinematics
    from app.ros.backend import RosFetch
    from app.ros.profile import load_profile

    return RosFetch(robot, profile=load_profile(profile_path), kin=kinematics())


def scene_from_robot(backend: RosFetch, *, voxel_m: float = 0.005) -> Scene:
    """Scan with the robot's head camera (left, ahead, right) and make the job's scene; the world is the base now.

    The backend keeps where that world sits in /odom, so the run later starts from the measured pose in it.
    """
    from app.ros.scan import scan_from_robot
    from app.world.cloud_io import voxel_downsample

    scan = scan_from_robot(backend.bridge, backend.profile, backend.monitor, backend.kin)
    backend.T_odom_world = scan.T_odom_world
    cloud = voxel_downsample(scan.cloud, voxel_m)
    return Scene(
        name=f"ros {backend.name}",
        cloud=cloud,
        Ts_world_camera=scan.Ts_world_camera,
        viewpoint_m=np.asarray(scan.Ts_world_camera[:, :3, 3]),  # every camera position (a scan may have several poses)
    )


def load_job_scene(spec: str, backend: RosFetch | None, *, cloud_to_base: str | None = None, seed: int = 0) -> Scene:
    """``ros`` (the robot's own scan, needs a ROS robot) or anything :func:`app.job.scene.load_scene` reads."""
    if spec == "ros":
        if backend is None:
            raise InputError("--scene ros scans with the robot's head camera: add --robot ws://HOST:PORT")
        return scene_from_robot(backend)
    return load_scene(spec, cloud_to_base=cloud_to_base, seed=seed)


def robot_and_scene(
    robot: str, profile_path: str | None, spec: str, *, cloud_to_base: str | None = None, seed: int = 0
) -> tuple[RosFetch | None, Scene]:
    """:func:`robot_backend` and then :func:`load_job_scene` with it (the CLI's and the web app's start).

    The scene's occluder starts building at once on another thread (seconds for a scan's mesh): the first
    plan needs it only at its end.
    """
    backend = robot_backend(robot, profile_path)
    scene = load_job_scene(spec, backend, cloud_to_base=cloud_to_base, seed=seed)
    scene.prefetch_occluder()
    return backend, scene


def watch_area(backend: RosFetch | None, monitor: AreaMonitor) -> RosAreaWatch | None:
    """A Fetch on ROS reports people in the treated area (presence topic, base laser) to ``monitor``; None on sim."""
    if backend is None:
        return None
    from app.ros.presence import RosAreaWatch

    return RosAreaWatch(backend.bridge, backend.profile, monitor.report).start()
