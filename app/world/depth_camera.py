"""A simulated Primesense Carmine depth camera: ray casting of the scene meshes with a published noise model.

Noise: Nguyen, Izadi & Lovell, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and
Tracking" (3DIMPVT 2012), eq. 5–6, measured on the same Primesense structured-light design:
axial σ_z(z, θ) = 0.0012 + 0.0019·(z − 0.4)² + 0.0001/√z · θ²/(π/2 − θ)² [m] (z [m], θ the angle of
incidence), lateral σ_L = 0.8 px · z / f. Missing returns: beyond the range, at grazing incidence, on
the far side of depth edges (the projector's shadow), and a small random dropout.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.exceptions import InputError
from app.world.cloud import Cloud
from app.world.demo_scene import DemoScene, SceneObject

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class DepthCameraParams:
    """Intrinsics and imperfections of the simulated head camera (defaults: the Fetch's Carmine 1.09)."""

    width_px: int = 640
    """Image width [px]."""
    height_px: int = 480
    """Image height [px]."""
    fx_px: float = 554.25
    """Focal length along x [px] (the makers' simulator: 60° horizontal field of view)."""
    fy_px: float = 554.25
    """Focal length along y [px]."""
    cx_px: float = 320.5
    """Principal point x [px]."""
    cy_px: float = 240.5
    """Principal point y [px]."""
    min_range_m: float = 0.35
    """Nearest depth with a return [m]."""
    max_range_m: float = 4.0
    """Farthest depth with a return [m]."""
    max_incidence_rad: float = float(np.deg2rad(75.0))
    """Surfaces seen at a larger angle of incidence give no return [rad]."""
    edge_jump_ratio: float = 0.03
    """A pixel whose neighbour is nearer by more than this fraction of its depth is lost (projector shadow)."""
    dropout_fraction: float = 0.002
    """Fraction of the remaining pixels lost at random."""
    noise: bool = True
    """Whether to add the axial and lateral noise of the model."""

    def __post_init__(self) -> None:
        """Validate the fields."""
        if self.width_px < 1 or self.height_px < 1:
            raise InputError(f"image size must be ≥ 1 px; got {self.width_px}×{self.height_px}")
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise InputError(f"focal lengths must be > 0 px; got {self.fx_px}, {self.fy_px}")
        if not 0 < self.min_range_m < self.max_range_m:
            raise InputError(f"need 0 < min range < max range; got {self.min_range_m}, {self.max_range_m} m")
        if not 0 < self.max_incidence_rad <= np.pi / 2:
            raise InputError(f"max incidence must be in (0, π/2] rad; got {self.max_incidence_rad}")
        if not 0 <= self.dropout_fraction < 1:
            raise InputError(f"dropout fraction must be in [0, 1); got {self.dropout_fraction}")

    @property
    def K(self) -> FloatArray:
        """The intrinsic matrix, shape (3, 3) [px]."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def fov_rad(self) -> tuple[float, float]:
        """Horizontal and vertical field of view [rad]."""
        return (2 * np.arctan(self.width_px / 2 / self.fx_px), 2 * np.arctan(self.height_px / 2 / self.fy_px))


def axial_sigma_m(depth_m: npt.ArrayLike, incidence_rad: npt.ArrayLike = 0.0) -> FloatArray:
    """Standard deviation of the depth noise, Nguyen et al. 2012 eq. 5 [m]."""
    z = np.asarray(depth_m, dtype=np.float64)
    th = np.minimum(np.asarray(incidence_rad, dtype=np.float64), np.deg2rad(85.0))
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(z) * th**2 / (np.pi / 2 - th) ** 2


@dataclasses.dataclass(frozen=True, kw_only=True)
class DepthFrame:
    """One organized depth image and its points."""

    depth_m: FloatArray
    """Depth along the optical axis, shape (H, W) [m]; NaN where there is no return."""
    points_camera_m: FloatArray
    """Points in the camera's optical frame (z forward, x right, y down), shape (H, W, 3); NaN where missing."""
    colors_rgb: npt.NDArray[np.uint8]
    """Colour of the object hit, shape (H, W, 3)."""
    T_world_camera: FloatArray
    """Pose of the optical frame in the world, shape (4, 4)."""

    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """Pixels with a return, shape (H, W)."""
        return np.isfinite(self.depth_m)

    def cloud_world(self) -> Cloud:
        """The returns as an unorganized cloud in the world frame."""
        ok = self.valid
        cam = Cloud(
            points_m=self.points_camera_m[ok], colors_rgb=self.colors_rgb[ok], frame="camera", source="demo camera"
        )
        return cam.transformed(self.T_world_camera, frame="world")


def T_world_camera_from_pan_tilt(
    eye_m: npt.ArrayLike = (0.1, 0.0, 1.1), *, pan_rad: float = 0.0, tilt_rad: float = float(np.deg2rad(40.0))
) -> FloatArray:
    """An optical-frame pose (z forward, x right, y down) looking along +x, panned left and tilted down.

    A stand-in for the robot's forward kinematics of ``head_camera_depth_optical_frame``.

    Args:
        eye_m: Optical centre in the world [m].
        pan_rad: Rotation about world +z (positive turns left) [rad].
        tilt_rad: Downward pitch of the optical axis below the horizontal [rad].
    """
    f = np.array([np.cos(tilt_rad) * np.cos(pan_rad), np.cos(tilt_rad) * np.sin(pan_rad), -np.sin(tilt_rad)])
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, f, np.asarray(eye_m, dtype=np.float64)
    return T


def _raycasting_scene(objects: Sequence[SceneObject]) -> o3d.t.geometry.RaycastingScene:
    rc = o3d.t.geometry.RaycastingScene()
    for o in objects:
        # open3d's stub of Tensor(np_array, dtype=None, device=None) drops the defaults: the calls are right.
        rc.add_triangles(
            o3d.core.Tensor(np.asarray(o.mesh.vertices, dtype=np.float32)),  # pyright: ignore[reportCallIssue]
            o3d.core.Tensor(np.asarray(o.mesh.faces, dtype=np.uint32)),  # pyright: ignore[reportCallIssue]
        )
    return rc


def render_depth(
    scene: DemoScene | Sequence[SceneObject],
    T_world_camera: npt.ArrayLike,
    *,
    camera: DepthCameraParams | None = None,
    seed: int = 0,
) -> DepthFrame:
    """Render one depth frame by ray casting the scene's meshes (Open3D RaycastingScene).

    Args:
        scene: The demo scene, or any objects to render.
        T_world_camera: Pose of the optical frame (z forward, x right, y down), shape (4, 4).
        camera: Intrinsics and imperfections; the Carmine's by default.
        seed: Seed of the noise and dropout (same seed, same frame).

    Returns:
        The organized depth frame.
    """
    cam = camera or DepthCameraParams()
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
        raise InputError(f"T_world_camera must be a rigid 4x4 transform; got shape {T.shape}")
    objects = tuple(scene.objects) if isinstance(scene, DemoScene) else tuple(scene)
    rng = np.random.default_rng(seed)
    h, w = cam.height_px, cam.width_px
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, np.ones_like(u)], axis=-1)
    d_world = d_cam @ T[:3, :3].T  # unnormalised: the ray parameter t is the depth z
    rays = np.concatenate([np.broadcast_to(T[:3, 3], d_world.shape), d_world], axis=-1).astype(np.float32)
    # (open3d's stub of Tensor drops the dtype and device defaults, as in _raycasting_scene)
    hit = _raycasting_scene(objects).cast_rays(o3d.core.Tensor(rays))  # pyright: ignore[reportCallIssue]
    z = hit["t_hit"].numpy().astype(np.float64)
    gid = hit["geometry_ids"].numpy()
    n_world = hit["primitive_normals"].numpy().astype(np.float64)

    d_unit = d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)
    incidence = np.arccos(np.clip(np.abs(np.einsum("hwk,hwk->hw", n_world, d_unit)), 0.0, 1.0))
    ok = np.isfinite(z) & (z >= cam.min_range_m) & (z <= cam.max_range_m) & (incidence <= cam.max_incidence_rad)
    z = np.where(ok, z, np.nan)
    # Projector shadow: the far side of a depth edge gets no pattern.
    near_nb = np.full_like(z, np.inf)
    zf = np.where(ok, z, np.inf)
    near_nb[1:, :] = np.minimum(near_nb[1:, :], zf[:-1, :])
    near_nb[:-1, :] = np.minimum(near_nb[:-1, :], zf[1:, :])
    near_nb[:, 1:] = np.minimum(near_nb[:, 1:], zf[:, :-1])
    near_nb[:, :-1] = np.minimum(near_nb[:, :-1], zf[:, 1:])
    ok &= ~(near_nb < z * (1 - cam.edge_jump_ratio))
    ok &= rng.random(z.shape) >= cam.dropout_fraction

    pts = d_cam * np.where(ok, z, np.nan)[..., None]
    if cam.noise:
        z_noisy = z + rng.standard_normal(z.shape) * axial_sigma_m(np.where(ok, z, 1.0), np.where(ok, incidence, 0.0))
        sigma_l = 0.8 / cam.fx_px * np.where(ok, z, 1.0)
        pts = d_cam * z_noisy[..., None]
        pts[..., :2] += rng.standard_normal((h, w, 2)) * sigma_l[..., None]
        z = z_noisy
    z = np.where(ok, z, np.nan)
    pts[~ok] = np.nan
    palette = np.array([o.color_rgb for o in objects] + [(0, 0, 0)], dtype=np.uint8)
    colors = palette[np.where(gid < len(objects), gid, len(objects))]
    return DepthFrame(depth_m=z, points_camera_m=pts, colors_rgb=colors, T_world_camera=T)


def scan_scene(
    scene: DemoScene | Sequence[SceneObject],
    Ts_world_camera: npt.ArrayLike,
    *,
    camera: DepthCameraParams | None = None,
    seed: int = 0,
) -> Cloud:
    """Render one or more views (e.g. head pans) and join their returns into one world-frame cloud.

    Args:
        scene: The demo scene, or any objects to render.
        Ts_world_camera: One optical-frame pose, shape (4, 4), or several, shape (V, 4, 4).
        camera: Intrinsics and imperfections; the Carmine's by default.
        seed: Seed of the noise; each view gets its own stream derived from it.

    Returns:
        The joined cloud, world frame, with the objects' colours.
    """
    return Cloud.concatenate([f.cloud_world() for f in scan_frames(scene, Ts_world_camera, camera=camera, seed=seed)])


def scan_frames(
    scene: DemoScene | Sequence[SceneObject],
    Ts_world_camera: npt.ArrayLike,
    *,
    camera: DepthCameraParams | None = None,
    seed: int = 0,
) -> list[DepthFrame]:
    """The depth frames :func:`scan_scene` joins (same seeds, so the same returns), one per view."""
    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    seeds = np.random.SeedSequence(seed).generate_state(len(Ts))
    return [render_depth(scene, T, camera=camera, seed=int(s)) for T, s in zip(Ts, seeds, strict=True)]


def later_frames(
    scene: DemoScene | Sequence[SceneObject],
    Ts_world_camera: npt.ArrayLike,
    frames_per_view: int,
    *,
    camera: DepthCameraParams | None = None,
    seed: int = 0,
) -> Iterator[DepthFrame]:
    """The frames a streaming camera gives after :func:`scan_frames`' first one, while each view is held still.

    A depth camera streams (the Carmine at 30 Hz): held at a view for ``frames_per_view`` frames, it returns the same
    surfaces with fresh noise and dropout each frame. Frame k (k ≥ 1) of every view has its own seed, drawn from
    (``seed``, k), so the first frames stay :func:`scan_frames`' own.

    Yields:
        Views' frames k = 1 … frames_per_view − 1, view by view within each k: (frames_per_view − 1)·V frames, one
        round of views at a time (a frame takes 7 MB).
    """
    if frames_per_view < 1:
        raise InputError(f"frames per view must be ≥ 1; got {frames_per_view}")
    for k in range(1, frames_per_view):
        k_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
        yield from scan_frames(scene, Ts_world_camera, camera=camera, seed=k_seed)
