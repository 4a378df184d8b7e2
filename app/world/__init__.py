"""The world the robot sees: demo scene, simulated depth camera, voxel model, occluder, surface helpers, 3D dose."""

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
from app.world.occluder import VoxelOccluder
from app.world.surface_helpers import (
    SurfacePatch,
    auto_corners,
    find_horizontal_surface,
    ransac_plane,
    snap_to_surface,
)
from app.world.surface_samples_3d import surface_samples_on_cloud
from app.world.voxel_model import VoxelModel

__all__ = [
    "Cloud",
    "DemoScene",
    "DemoSceneParams",
    "DepthCameraParams",
    "DepthFrame",
    "SceneObject",
    "SurfacePatch",
    "T_world_camera_from_pan_tilt",
    "VoxelModel",
    "VoxelOccluder",
    "auto_corners",
    "axial_sigma_m",
    "build_demo_scene",
    "find_horizontal_surface",
    "ransac_plane",
    "render_depth",
    "scan_scene",
    "snap_to_surface",
    "surface_samples_on_cloud",
]
