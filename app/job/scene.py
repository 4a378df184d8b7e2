"""The scene a job runs in: the demo room seen by the simulated head camera, or a real cloud from a file."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import threading
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.world.cloud import Cloud

if TYPE_CHECKING:
    from app.world.demo_scene import DemoScene

FloatArray = npt.NDArray[np.float64]

_PREFETCH_LOCK = threading.Lock()
"""Guards a scene's started occluder build (one per scene, whichever thread asks first)."""
_BUILD_LOCK = threading.Lock()
"""Held through an occluder build in the asking thread: two threads asking at once (the web app's warm-up and
its plan made ahead, before the disk cache holds the scan) share one build instead of running two (a cold
build of the demo is a minute on two cores; two at once took twice that)."""

DEMO_HEAD_PANS_RAD = (-0.55, 0.0, 0.55)
"""The demo robot looks left, ahead and right to see the whole table (the Carmine's FoV is 58°)."""
DEMO_HEAD_TILT_RAD = 0.75
"""Head tilt for the demo scan (down towards the table) [rad]."""
DEMO_CLOUD_VOXEL_M = 0.005
"""The demo scan's cloud is thinned by a voxel filter of this edge [m]."""
DEMO_FRAMES_PER_VIEW = 8
"""Depth frames the demo's camera streams at each view (0.27 s at the Carmine's 30 Hz), all fused into the mesh
occluder: their noise averages out. The cloud keeps each view's first frame. With one frame per view, table
points 5 mm from the box's walls came out up to 0.20 darker than the exact meshes, with 8 frames 0.045
(docs/world.md, "Mesh occluder")."""
DEMO_SURVEY_TORSO_M = 0.38
"""Torso lift of the survey poses other than the start [m]: a camera higher over the table sees the box's
top and the far faces at less grazing incidence (a ray with no return frees no space)."""
DEMO_SURVEY_POSES = (
    (0.0, 0.0, 0.0, DEMO_HEAD_TILT_RAD, 0.0, DEMO_HEAD_PANS_RAD),
    (1.5, 0.0, math.pi, DEMO_HEAD_TILT_RAD, DEMO_SURVEY_TORSO_M, DEMO_HEAD_PANS_RAD),
    (0.75, 1.05, -math.pi / 2, DEMO_HEAD_TILT_RAD, DEMO_SURVEY_TORSO_M, (0.0,)),
    (0.75, -1.05, math.pi / 2, DEMO_HEAD_TILT_RAD, DEMO_SURVEY_TORSO_M, (0.0,)),
)
"""Where the demo robot scans from: base x, y [m], yaw [rad] in the world (= the base at the start), head
tilt [rad], torso lift [m] and head pans [rad].

The start pose (facing +x, the table 0.45 m ahead), the pose across the table (base at x = 1.5 m facing −x:
the job's U-turn passes there) and the two short ends (0.45 m off them, facing the table; one pan sees its
0.6 m width). From the start alone the space behind the box and the mug (as the camera sees them) and in
front of the box's −y side (77–79° incidence: no return) is unseen, and counted solid: table points there
came out darker than the truth by 0.5–0.98 (docs/world.md, "Mesh occluder")."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scene:
    """A cloud in the world frame, the world model built from it, and (for the demo) its ground truth."""

    name: str
    cloud: Cloud
    """The cloud, world frame."""
    voxel_resolution_m: float = 0.01
    is_demo: bool = False
    """The scene is the built-in demo: :attr:`demo` is its ground truth."""
    Ts_world_camera: FloatArray | None = None
    """Camera poses of the scan's depth images (one per image, a pose held for several frames repeats), when known."""
    viewpoint_m: FloatArray | None = None
    """Where the sensor stood: one position (3,), or every camera position of the scan (V, 3) [m]. Normals of
    the real surface are turned towards it (with several: towards the nearest camera that saw the point)."""
    depth_images_m: tuple[npt.NDArray[np.float32], ...] | None = None
    """The scan's depth images, one per camera pose (H, W) [m], 0 where no return, when known."""
    camera_K: FloatArray | None = None
    """Intrinsics of those images, shape (3, 3) [px]."""

    @cached_property
    def demo(self) -> DemoScene | None:
        """The ``app.world.DemoScene`` ground truth when the scene is the demo, else None.

        Its meshes are built when first asked for: a plan from the cached scan needs none of them, nor trimesh
        (a second's import).
        """
        if not self.is_demo:
            return None
        from app.world.demo_scene import build_demo_scene

        return build_demo_scene()

    @cached_property
    def voxels(self):
        """The occupancy grid of the cloud."""
        from app.world.voxel_model import VoxelModel

        return VoxelModel.from_points(self.cloud.points_m, resolution_m=self.voxel_resolution_m)

    @cached_property
    def occluder(self):
        """Shadow test: the mesh of the depth frames when the scan's frames are known, else the voxels.

        The mesh occluder and its per-point table come from the disk cache (``app/job/scene_cache.py``) when
        the same frames were seen before by the same code; :meth:`save_cache` stores what a plan added. Started
        by :meth:`prefetch_occluder`, it is the one that build gives.
        """
        with _PREFETCH_LOCK:
            job = self.__dict__.get("_occluder_job")
        if job is not None:
            try:
                return job.result()
            finally:  # done (a failed build is tried again on the next call, as without the prefetch)
                with _PREFETCH_LOCK:
                    self.__dict__.pop("_occluder_job", None)
        return self._build_occluder_once()

    def built_occluder(self):
        """The occluder when it is built already, else None: no waiting for a build, none started."""
        return self.__dict__.get("occluder")

    def occluder_build_pending(self) -> bool:
        """Whether the next use of :attr:`occluder` fuses it from the depth frames: not built, not on disk.

        That build takes about a minute for the demo's survey on two cores (once per scan: it is cached), which
        the web app says while a plan waits for it.
        """
        return "occluder" not in self.__dict__ and self._frames_on_disk() is False

    def _frames_on_disk(self) -> bool | None:
        """Whether the disk cache holds the mesh occluder of the scan's depth frames (None: no frames to fuse)."""
        if self.depth_images_m is None or self.camera_K is None or self.Ts_world_camera is None:
            return None
        from app.job import scene_cache

        return scene_cache.has(self._occluder_key_of_frames)

    @cached_property
    def _occluder_key_of_frames(self) -> str:
        """The mesh occluder's disk-cache key: a hash of the depth frames (the demo's 64: 79 MB, 0.14 s), once."""
        from app.job import scene_cache

        return scene_cache.key_of("mesh-occluder", *(self.depth_images_m or ()), self.camera_K, self.Ts_world_camera)

    @cached_property
    def floor_free(self):
        """``floor_free(x, y)`` for base placement, from the whole cloud (``app.world.obstacles.floor_free_from``)."""
        from app.world.obstacles import floor_free_from

        return floor_free_from(self.cloud.points_m)

    def prefetch_occluder(self) -> None:
        """Start building (or reading) the mesh occluder on another thread, unless it is built or started already.

        The mesh occluder of the demo's scan takes seconds to rebuild from the disk cache (its ray-casting
        structures); a plan needs it only for the real surface's dose map, at its end. Without depth frames
        (the voxel occluder, quick once the voxels exist), when the disk cache does not hold it (a whole build,
        tens of seconds, runs in turn, where Ctrl-C stops it), or where parallel kernels may not run from two
        threads at once (``app.compiled.parallel_thread_safe``), nothing is started.
        """
        from app.background import Background
        from app.compiled import parallel_thread_safe

        # No frames: the voxel occluder, nothing slow to start. A build from the depth frames runs parallel kernels,
        # beside the plan's only where that is safe. Not on disk: a whole build (tens of seconds), in turn, where
        # Ctrl-C stops it.
        if not self._frames_on_disk() or not parallel_thread_safe():
            return
        with _PREFETCH_LOCK:
            if "occluder" not in self.__dict__ and "_occluder_job" not in self.__dict__:
                self.__dict__["_occluder_job"] = Background(self._build_occluder_once, name="uvbot-occluder")

    def _build_occluder_once(self):
        with _BUILD_LOCK:  # one build: a thread that asks meanwhile (the plan beside the warm-up) waits for it
            occ = self.__dict__.get("occluder")
            if occ is None:
                occ = self._build_occluder()
                self.__dict__["occluder"] = occ  # seen by a waiting thread before cached_property stores it
            return occ

    def _build_occluder(self):
        if self.depth_images_m is not None and self.camera_K is not None and self.Ts_world_camera is not None:
            from app.job import scene_cache
            from app.world.mesh_occluder import occluder_from_depth

            key = self._occluder_key_of_frames
            stored = scene_cache.load(key)
            occ = None
            if stored is not None:
                with contextlib.suppress(Exception):  # another form of occluder: built again below
                    occ = scene_cache.occluder_from_arrays(stored)
            if occ is None:
                occ = occluder_from_depth(self.depth_images_m, self.camera_K, self.Ts_world_camera)
                arrays = scene_cache.occluder_arrays(occ)
                if arrays is not None:
                    scene_cache.store(key, arrays)
            table = scene_cache.load(f"{key}-table")
            restored = table is not None and scene_cache.restore_table(occ, table)
            self.__dict__["_occluder_key"] = key
            self.__dict__["_table_rows_stored"] = scene_cache.table_rows(occ) if restored else 0
            return occ
        from app.world.occluder import VoxelOccluder

        return VoxelOccluder(self.voxels)

    def save_cache(self) -> None:
        """Store the mesh occluder's per-point table on disk when plans added points to it (CLI: after a plan)."""
        key = self.__dict__.get("_occluder_key")
        occ = self.__dict__.get("occluder")
        if key is None or occ is None:
            return
        from app.job import scene_cache

        rows = scene_cache.table_rows(occ)
        if rows > self.__dict__.get("_table_rows_stored", 0):
            table = scene_cache.table_arrays(occ)
            if table is not None:
                scene_cache.store(f"{key}-table", table)
                self.__dict__["_table_rows_stored"] = rows

    def surface_offset(self, points_m: FloatArray, direction: FloatArray) -> FloatArray:
        """Distance along ``direction`` to the real surface under each point (NaN where none) [m]."""
        return self.voxels.surface_offset_m(points_m, direction, max_range_m=0.3, start_above_m=0.05)


def demo_camera_poses(kin, survey: tuple = DEMO_SURVEY_POSES) -> FloatArray:
    """The head camera's optical-frame poses in the world for each survey pose and head pan, shape (V, 4, 4).

    Args:
        kin: The robot's kinematics (``FetchKinematics``: ``T_base_head_camera``).
        survey: (base x [m], base y [m], yaw [rad], head tilt [rad], torso lift [m], head pans [rad]) per base
            pose, world frame.
    """
    Ts = []
    for x, y, yaw, tilt, torso, pans in survey:
        T_world_base = np.eye(4)
        c, s = math.cos(yaw), math.sin(yaw)
        T_world_base[:2, :2] = ((c, -s), (s, c))
        T_world_base[:2, 3] = (x, y)
        Ts += [T_world_base @ kin.T_base_head_camera((pan, tilt), torso) for pan in pans]
    return np.stack(Ts)


def held_view_depth_images(
    demo: DemoScene, Ts_views: FloatArray, K: FloatArray, first_frames: list, *, seed: int = 0
) -> tuple[tuple[npt.NDArray[np.float32], ...], FloatArray]:
    """Depth images of every view held for :data:`DEMO_FRAMES_PER_VIEW` frames, and one camera pose per image.

    Args:
        demo: The scene the simulated camera sees.
        Ts_views: The views' optical-frame poses, shape (V, 4, 4).
        K: The camera's intrinsics [px].
        first_frames: ``scan_frames(demo, Ts_views, seed=seed)``, the frames the cloud is made of.
        seed: Seed of the sensor's noise.

    Returns:
        The V·frames depth images, the views' first frames first, and their poses (V·frames, 4, 4).
    """
    from app.world.depth_camera import later_frames
    from app.world.mesh_occluder import depth_image_from_points

    frames = itertools.chain(first_frames, later_frames(demo, Ts_views, DEMO_FRAMES_PER_VIEW, seed=seed))
    depths = tuple(depth_image_from_points(f.points_camera_m.reshape(-1, 3), K, f.depth_m.shape) for f in frames)
    return depths, np.concatenate([Ts_views] * DEMO_FRAMES_PER_VIEW)


def load_scene(spec: str = "demo", *, cloud_to_base: str | None = None, seed: int = 0) -> Scene:
    """``demo`` (the simulated room, seen by the simulated head camera) or a cloud file.

    Args:
        spec: "demo" or a .pcd/.ply/.xyz/.npz path.
        cloud_to_base: "x y z roll pitch yaw" of the cloud's frame in the robot base frame (file clouds).
        seed: Seed of the simulated sensor's noise.
    """
    from app.world.cloud_io import load_cloud, parse_cloud_to_base, voxel_downsample

    if spec == "demo":
        if cloud_to_base is not None:
            raise InputError("--cloud-to-base applies to a cloud file, not to the demo scene")
        from app.job import scene_cache
        from app.robot.kinematics import FetchKinematics
        from app.world.cloud import Cloud

        key = scene_cache.key_of(
            "demo-scan", seed, DEMO_SURVEY_POSES, DEMO_HEAD_TILT_RAD, DEMO_CLOUD_VOXEL_M, DEMO_FRAMES_PER_VIEW
        )
        stored = scene_cache.load(key)
        demo = None
        if stored is not None and {"points_m", "frame", "source", "Ts", "K", "depths"} <= stored.keys():
            cloud = Cloud(
                points_m=stored["points_m"], colors_rgb=stored.get("colors_rgb"), frame=str(stored["frame"]),
                source=str(stored["source"]),
            )  # fmt: skip
            Ts, K, depths = stored["Ts"], stored["K"], tuple(stored["depths"])
        else:
            from app.world.demo_scene import build_demo_scene
            from app.world.depth_camera import DepthCameraParams, scan_frames

            demo = build_demo_scene()
            Ts = demo_camera_poses(FetchKinematics(), DEMO_SURVEY_POSES)
            frames = scan_frames(demo, Ts, seed=seed)
            cloud = voxel_downsample(Cloud.concatenate([f.cloud_world() for f in frames]), DEMO_CLOUD_VOXEL_M)
            K = DepthCameraParams().K
            depths, Ts = held_view_depth_images(demo, Ts, K, frames, seed=seed)
            arrays = {"points_m": cloud.points_m, "frame": np.array(cloud.frame), "source": np.array(cloud.source),
                      "Ts": Ts, "K": K, "depths": np.stack(depths)}  # fmt: skip
            if cloud.colors_rgb is not None:
                arrays["colors_rgb"] = cloud.colors_rgb
            scene_cache.store(key, arrays)
        scene = Scene(
            name="demo", cloud=cloud, is_demo=True, Ts_world_camera=Ts,
            viewpoint_m=Ts[: len(Ts) // DEMO_FRAMES_PER_VIEW, :3, 3].copy(),
            depth_images_m=depths, camera_K=K,
        )  # fmt: skip
        if demo is not None:
            scene.__dict__["demo"] = demo  # the ground truth the scan was just made from (cached_property's slot)
        return scene
    path = Path(spec)
    T = parse_cloud_to_base(cloud_to_base) if cloud_to_base is not None else None
    cloud = load_cloud(path, T_world_cloud=T, voxel_m=0.005)
    # With a transform the cloud is in the sensor's frame, so the sensor sits at its origin; without one
    # the sensor's position is unknown (normals then face the marked plane's side).
    viewpoint = None if T is None else T[:3, 3].copy()
    return Scene(name=path.name, cloud=cloud, viewpoint_m=viewpoint)
