"""Point cloud files (.pcd, .ply, .xyz, .npz) into world-frame clouds, and the cloud-to-base transform string."""

from __future__ import annotations

import contextlib
import dataclasses
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.exceptions import CloudError, InputError
from app.geometry import rpy_to_matrix
from app.world.cloud import Cloud
from app.world.cloud_headers import check_xyz_rows, expected_pcd_points, expected_ply_points

FloatArray = npt.NDArray[np.float64]

CLOUD_FORMATS = (".pcd", ".ply", ".xyz", ".npz")
"""File name suffixes :func:`load_cloud` reads."""

_TRANSFORM_HELP = (
    'expected "x y z roll pitch yaw" (metres and radians; append "deg" for degrees), '
    "or 16 numbers of a row-major 4x4 matrix"
)


def parse_cloud_to_base(text: str) -> FloatArray:
    """Parse the ``--cloud-to-base`` transform T_base_cloud.

    Accepted: ``"x y z roll pitch yaw"`` (m, rad; commas allowed), the same with a trailing ``deg``
    (angles in degrees) or ``rad``, or 16 numbers (a row-major 4x4 rigid transform). The angles
    follow URDF's convention, R = Rz(yaw)·Ry(pitch)·Rx(roll). Degrees need the explicit suffix
    so that "1.57" is never silently read as 1.57°.

    Args:
        text: The transform as typed by the user.

    Returns:
        T_base_cloud, shape (4, 4).

    Raises:
        InputError: The text does not parse, has the wrong count of numbers, or the matrix is not rigid.
    """
    tokens = [t for t in re.split(r"[\s,;]+", text.strip()) if t]
    unit = "rad"
    if tokens and tokens[-1].lower() in ("deg", "rad"):
        unit = tokens.pop().lower()
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"cloud-to-base transform {text!r} does not parse: {_TRANSFORM_HELP}") from None
    if not all(np.isfinite(values)):
        raise InputError(f"cloud-to-base transform {text!r} holds a non-finite number")
    if len(values) == 6:
        x, y, z, roll, pitch, yaw = values
        if unit == "deg":
            roll, pitch, yaw = np.deg2rad([roll, pitch, yaw])
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(roll, pitch, yaw)
        T[:3, 3] = (x, y, z)
        return T
    if len(values) == 16:
        if unit == "deg":
            raise InputError(f"cloud-to-base matrix {text!r}: a 4x4 matrix takes no 'deg' suffix")
        T = np.array(values, dtype=np.float64).reshape(4, 4)
        R = T[:3, :3]
        if not (
            np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0 and np.allclose(T[3], [0, 0, 0, 1])
        ):
            raise InputError(f"cloud-to-base matrix {text!r} is not a rigid transform (rotation + translation)")
        return T
    raise InputError(f"cloud-to-base transform {text!r} has {len(values)} numbers: {_TRANSFORM_HELP}")


@contextlib.contextmanager
def _quiet_open3d() -> Iterator[None]:
    """Open3D's own warnings off (they go to stdout and would break ``--json``); we check the result."""
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        yield
    finally:
        o3d.utility.set_verbosity_level(level)


def _read_npz(path: Path) -> tuple[FloatArray, npt.NDArray[np.uint8] | None]:
    with np.load(path) as data:
        key = next((k for k in ("points", "points_m", "xyz") if k in data.files), None)
        if key is None:
            raise CloudError(
                f"{path}: an .npz cloud needs an array 'points' of shape (N, 3) or (H, W, 3); has {data.files}"
            )
        pts = np.asarray(data[key], dtype=np.float64)
        colors = None
        for ck in ("colors", "colors_rgb", "rgb"):
            if ck in data.files:
                colors = np.asarray(data[ck])
    if pts.shape[-1] != 3:
        raise CloudError(f"{path}: '{key}' must have a last dimension of 3; got shape {pts.shape}")
    pts = pts.reshape(-1, 3)
    if colors is not None:
        colors = colors.reshape(-1, 3)
        if colors.shape != pts.shape:
            raise CloudError(f"{path}: colours of shape {colors.shape} do not match {pts.shape[0]} points")
        if np.issubdtype(colors.dtype, np.floating) and np.nanmax(colors, initial=0.0) <= 1.0:
            colors = np.round(colors * 255.0)
        colors = np.clip(np.nan_to_num(colors), 0, 255).astype(np.uint8)
    return pts, colors


MAX_COORDINATE_M = 1.0e4
"""A point farther than this from the cloud's origin is corrupt data, not a measurement (10 km) [m]."""


def _read_open3d(path: Path) -> tuple[FloatArray, npt.NDArray[np.uint8] | None]:
    data = path.read_bytes()
    suffix = path.suffix.lower()
    if suffix == ".ply":
        expected = expected_ply_points(path, data)
    elif suffix == ".pcd":
        expected = expected_pcd_points(path, data)
    else:
        expected = check_xyz_rows(path, data)
    with _quiet_open3d():
        pc = o3d.io.read_point_cloud(path, remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pc.points, dtype=np.float64)
    if pts.shape[0] != expected:
        raise CloudError(
            f"{path}: Open3D read {pts.shape[0]} points where the file holds {expected}: refusing a partial cloud"
        )
    colors = None
    if pc.has_colors() and len(pc.colors) == len(pts):
        colors = np.clip(np.round(np.asarray(pc.colors) * 255.0), 0, 255).astype(np.uint8)
    return pts, colors


def load_cloud(path: str | Path, *, T_world_cloud: npt.ArrayLike | None = None, voxel_m: float | None = None) -> Cloud:
    """Read a point cloud file, drop missing returns, bring it into the world frame, optionally downsample.

    Organized clouds (a 640×480 PCD, an (H, W, 3) npz array) are flattened; NaN/inf points dropped.

    Args:
        path: A ``.pcd``, ``.ply``, ``.xyz`` (Open3D) or ``.npz`` (array ``points`` (N,3)|(H,W,3) [m],
            optional ``colors`` 0–255 or 0–1) file.
        T_world_cloud: Transform from the file's frame to the world (= base at start) frame, shape (4, 4);
            None keeps the file's frame (the cloud is then labelled "file").
        voxel_m: When given, voxel-downsample to this edge length [m].

    Returns:
        The cloud.

    Raises:
        CloudError: Missing file, unknown format, unreadable, empty or all-NaN.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in CLOUD_FORMATS:
        raise CloudError(f"{p}: unknown point cloud format '{suffix or '(none)'}'; allowed: {', '.join(CLOUD_FORMATS)}")
    if not p.is_file():
        raise CloudError(f"{p}: no such point cloud file")
    try:
        pts, colors = _read_npz(p) if suffix == ".npz" else _read_open3d(p)
    except Exception as exc:  # a corrupt .npz raises BadZipFile, EOFError, KeyError, MemoryError…
        if isinstance(exc, CloudError):
            raise
        raise CloudError(f"{p}: cannot read it as {suffix}: {exc}") from None
    if pts.shape[0] == 0:
        raise CloudError(
            f"{p}: the cloud is empty (or not a readable {suffix} file; allowed: {', '.join(CLOUD_FORMATS)})"
        )
    finite = np.all(np.isfinite(pts), axis=1)
    if not np.any(finite):
        raise CloudError(f"{p}: all {pts.shape[0]} points are NaN or infinite (no returns)")
    far = np.abs(pts[finite]).max(axis=1) > MAX_COORDINATE_M
    if np.any(far):
        i = int(np.flatnonzero(finite)[np.argmax(far)])
        raise CloudError(
            f"{p}: point {i + 1} at {pts[i].tolist()} lies more than {MAX_COORDINATE_M:g} m from the origin:"
            " corrupt data (or not metres)"
        )
    cloud = Cloud(
        points_m=pts[finite], colors_rgb=None if colors is None else colors[finite], frame="file", source=str(p)
    )
    if T_world_cloud is not None:
        cloud = cloud.transformed(T_world_cloud, frame="world")
    if voxel_m is not None:
        cloud = voxel_downsample(cloud, voxel_m)
    return cloud


def voxel_downsample(cloud: Cloud, voxel_m: float) -> Cloud:
    """One point per occupied voxel of edge ``voxel_m`` (the centroid; colours averaged) — Open3D's voxel filter.

    Raises:
        InputError: ``voxel_m`` is not > 0.
    """
    if not (np.isfinite(voxel_m) and voxel_m > 0):
        raise InputError(f"voxel size must be > 0 m; got {voxel_m}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(cloud.points_m)))
    if cloud.colors_rgb is not None:
        pc.colors = o3d.utility.Vector3dVector(cloud.colors_rgb.astype(np.float64) / 255.0)
    down = pc.voxel_down_sample(float(voxel_m))
    colors = None
    if cloud.colors_rgb is not None:
        colors = np.clip(np.round(np.asarray(down.colors) * 255.0), 0, 255).astype(np.uint8)
    return dataclasses.replace(cloud, points_m=np.asarray(down.points), colors_rgb=colors)
