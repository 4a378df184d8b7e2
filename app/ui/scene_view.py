"""The 3D scene: the coloured cloud (or its voxels), the Fetch from our URDF, the lamp's light cone, the base handle."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import numpy.typing as npt
import viser
import viser.transforms as vtf
import yourdfpy
from trimesh.visual import TextureVisuals
from trimesh.visual.material import PBRMaterial
from viser.extras import ViserUrdf

from app.geometry import rotation_to_wxyz
from app.robot.kinematics import DEFAULT_URDF, LAMP_FRAME, FetchKinematics

FloatArray = npt.NDArray[np.float64]

CONE_SEGMENTS = 32
CONE_RGB = (120, 80, 255)
"""365 nm reads as violet."""
ROBOT_ROUGHNESS = 0.7
AMBIENT_INTENSITY = 0.6
"""Fills what viser's two directional lights leave dark, in place of the environment map.

The page draws without viser's default environment map: image-based lighting was the dearest shading in
software WebGL (the robot's links ~35 ms of a ~125 ms frame; ~80 ms without it). The robot's links then
need a matte material: the URDF's meshes carry colours only, which a glTF loader shades as rough
metal, black without an environment to reflect."""


FIRST_VIEW_OFFSET = np.array([-1.1, -1.3, 1.2])
"""Where the page's first camera stands relative to the middle of robot and table, per metre of their extent:
behind the robot, to its right and above, so both fill the view and the table's top is seen."""


def first_view(
    surface_corners_m: npt.ArrayLike | None, T_world_base: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """(camera position, look-at point) [m] of the page's first view: the robot and the surface to mark.

    Args:
        surface_corners_m: The suggested corners of the surface in front of the robot, shape (P, 3), or None
            (then a point 0.8 m ahead of the robot at table height stands for it).
        T_world_base: The robot's base pose (4, 4); the identity by default.
    """
    T = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
    robot = T[:3, 3] + np.array([0.0, 0.0, 0.6])
    if surface_corners_m is None:
        pts = np.array([T[:3, :3] @ [0.8, 0.0, 0.0] + T[:3, 3] + [0.0, 0.0, 0.72]])
    else:
        pts = np.asarray(surface_corners_m, dtype=np.float64).reshape(-1, 3)
    both = np.vstack([pts, robot])
    look_at = 0.5 * (both.min(axis=0) + both.max(axis=0))
    extent = max(float(np.linalg.norm(both.max(axis=0) - both.min(axis=0))), 0.8)
    return look_at + FIRST_VIEW_OFFSET * extent, look_at


def cone_mesh(radius_m: float, length_m: float, segments: int = CONE_SEGMENTS) -> tuple[FloatArray, np.ndarray]:
    """An open cone with its apex at the origin, opening along +z to a circle of ``radius_m`` at ``length_m``.

    Returns:
        (vertices (segments + 1, 3) [m], faces (segments, 3)).
    """
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([radius_m * np.cos(ang), radius_m * np.sin(ang), np.full(segments, length_m)])
    vertices = np.vstack([[0.0, 0.0, 0.0], ring])
    idx = np.arange(segments)
    faces = np.column_stack([np.zeros(segments, int), 1 + idx, 1 + (idx + 1) % segments])
    return vertices, faces


def matte_urdf(urdf_path: Path) -> yourdfpy.URDF:
    """The robot description with its meshes, each link's colour as a non-metallic glTF material."""
    urdf = yourdfpy.URDF.load(
        urdf_path, build_scene_graph=True, load_meshes=True,
        filename_handler=partial(yourdfpy.filename_handler_magic, dir=Path(urdf_path).parent),
    )  # fmt: skip
    for mesh in urdf.scene.geometry.values():
        rgba = np.asarray(mesh.visual.face_colors, dtype=np.float64).mean(axis=0) / 255.0
        mesh.visual = TextureVisuals(
            material=PBRMaterial(baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=ROBOT_ROUGHNESS)
        )
    return urdf


def T_to_wxyz_position(T: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A 4x4 transform → (wxyz (4,), position (3,)) for a viser node."""
    return rotation_to_wxyz(T[:3, :3]), np.asarray(T[:3, 3], dtype=np.float64)


class SceneView:
    """Owns the scene nodes that show the world and the robot; every tab sees the same nodes."""

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        cloud_points_m: FloatArray,
        cloud_colors: npt.NDArray[np.uint8],
        point_size_m: float = 0.013,
        voxel_centers_m: FloatArray | None = None,
        voxel_size_m: float | None = None,
        urdf_path: Path = DEFAULT_URDF,
        kinematics: FetchKinematics | None = None,
    ) -> None:
        """Add the cloud, voxels (hidden), robot, lamp cone and base-pose handle to the scene.

        Args:
            server: The viser server.
            cloud_points_m: Cloud in the world frame, shape (N, 3) [m].
            cloud_colors: Shape (N, 3) uint8.
            point_size_m: Edge of a point sprite [m].
            voxel_centers_m: Occupied voxel centres, shape (V, 3) [m], or None when the scene has no voxels.
            voxel_size_m: Edge length of a voxel [m].
            urdf_path: The robot description (ours, in assets/fetch_urdf).
            kinematics: FK for the lamp pose; loaded from ``urdf_path`` when None.
        """
        self.server = server
        self.kin = kinematics or FetchKinematics(urdf_path)
        scene = server.scene
        scene.set_up_direction("+z")
        scene.configure_default_lights(cast_shadow=False)  # shadow maps double the cost of a frame in software WebGL
        scene.configure_environment_map(None)
        scene.add_light_ambient("/lights/ambient", intensity=AMBIENT_INTENSITY)
        self.cloud = scene.add_point_cloud(
            "/world/cloud",
            np.asarray(cloud_points_m, np.float32),
            np.asarray(cloud_colors, np.uint8),
            point_size=float(point_size_m),
        )
        self.voxels: viser.BatchedMeshHandle | None = None
        if voxel_centers_m is not None and voxel_size_m is not None and len(voxel_centers_m):
            s = voxel_size_m / 2
            corners = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)])
            faces = np.array(
                [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                 [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
            )  # fmt: skip
            centers = np.asarray(voxel_centers_m, np.float32)
            self.voxels = scene.add_batched_meshes_simple(
                "/world/voxels",
                vertices=corners,
                faces=faces,
                batched_wxyzs=np.tile(np.array([1.0, 0, 0, 0], np.float32), (len(centers), 1)),
                batched_positions=centers,
                batched_colors=(170, 170, 190),
                visible=False,
            )
        self.base_frame = scene.add_frame("/fetch", show_axes=False)
        self.urdf = ViserUrdf(server, matte_urdf(Path(urdf_path)), root_node_name="/fetch")
        self._joint_names = self.urdf.get_actuated_joint_names()
        self.lamp_frame = scene.add_frame("/lamp", show_axes=False)
        self.cone: viser.MeshHandle | None = None
        self.base_handle = scene.add_transform_controls(
            "/base_handle", scale=0.35, active_axes=(True, True, False), disable_sliders=False, depth_test=False
        )

    def set_voxel_view(self, on: bool) -> None:
        """Show voxels instead of points (no-op when the scene has no voxels)."""
        if self.voxels is None:
            return
        self.voxels.visible = on
        self.cloud.visible = not on

    def set_cone(self, footprint_radius_m: float, height_m: float) -> None:
        """(Re)draw the light cone: apex on the lamp face, reaching the footprint at the working height."""
        v, f = cone_mesh(footprint_radius_m, height_m)
        if self.cone is not None:
            self.cone.remove()
        self.cone = self.server.scene.add_mesh_simple(
            "/lamp/cone", v, f, color=CONE_RGB, opacity=0.25, side="double", cast_shadow=False, receive_shadow=False
        )

    def set_robot(self, q: npt.ArrayLike, T_world_base: npt.ArrayLike | None = None) -> None:
        """Move the drawn robot (planner joints q (8,) [m, rad]) and its base; the lamp cone follows."""
        T_wb = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        cfg = self.kin.viewer_cfg(q)
        T_wl = T_wb @ self.kin.fk(q, LAMP_FRAME)
        with self.server.atomic():
            self.base_frame.wxyz, self.base_frame.position = T_to_wxyz_position(T_wb)
            self.urdf.update_cfg(np.array([cfg.get(name, 0.0) for name in self._joint_names]))
            self.lamp_frame.wxyz, self.lamp_frame.position = T_to_wxyz_position(T_wl)

    def set_base_handle(self, T_world_base: npt.ArrayLike) -> None:
        """Put the base-pose handle at a base pose (4, 4)."""
        self.base_handle.wxyz, self.base_handle.position = T_to_wxyz_position(np.asarray(T_world_base))

    def base_handle_pose(self) -> FloatArray:
        """The base pose the handle shows, T_world_base (4, 4), kept planar (z = 0, yaw only)."""
        yaw = vtf.SO3(np.asarray(self.base_handle.wxyz)).compute_yaw_radians()
        T = np.eye(4)
        T[:3, :3] = vtf.SO3.from_z_radians(yaw).as_matrix()
        T[:2, 3] = np.asarray(self.base_handle.position)[:2]
        return T

    def on_base_moved(self, callback: Callable[[FloatArray], None]) -> None:
        """Call ``callback(T_world_base)`` when the handle is dragged."""
        self.base_handle.on_update(lambda _: callback(self.base_handle_pose()))
