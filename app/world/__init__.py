"""The world the robot sees: demo scene, simulated depth camera, voxel model, surface helpers, 3D dose."""

from app.world.cloud import Cloud
from app.world.demo_scene import DemoScene, DemoSceneParams, SceneObject, build_demo_scene
from app.world.depth_camera import (
    DepthCameraParams,
    DepthFrame,
    T_world_camera_from_pan_tilt,
    axial_sigma_m,
    render_depth,
    scan_scene,
)

__all__ = [
    "Cloud",
    "DemoScene",
    "DemoSceneParams",
    "DepthCameraParams",
    "DepthFrame",
    "SceneObject",
    "T_world_camera_from_pan_tilt",
    "axial_sigma_m",
    "build_demo_scene",
    "render_depth",
    "scan_scene",
]
