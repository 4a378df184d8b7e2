"""Tests of point cloud loading, the cloud-to-base transform string and voxel downsampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from app.exceptions import CloudError, InputError
from app.world.cloud import Cloud
from app.world.cloud_io import load_cloud, parse_cloud_to_base, voxel_downsample

KINECT = Path("data/pointclouds/milk_cartoon_all_small_clorox.pcd")


def _organized_with_holes(rng: np.random.Generator) -> np.ndarray:
    pts = rng.uniform(-1.0, 1.0, size=(48, 64, 3))
    pts[::7, ::5] = np.nan
    return pts


@pytest.mark.parametrize("suffix", [".pcd", ".ply", ".xyz", ".npz"])
def test_round_trip_drops_nans(tmp_path: Path, suffix: str) -> None:
    """Every format returns exactly the finite points written (float32 precision), NaN rows dropped."""
    pts = _organized_with_holes(np.random.default_rng(0))
    finite = pts.reshape(-1, 3)[np.all(np.isfinite(pts.reshape(-1, 3)), axis=1)]
    path = tmp_path / f"cloud{suffix}"
    if suffix == ".npz":
        np.savez(path, points=pts)
    else:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(finite))
        assert o3d.io.write_point_cloud(path, pc)
    cloud = load_cloud(path)
    assert len(cloud) == 48 * 64 - len(range(0, 48, 7)) * len(range(0, 64, 5))
    np.testing.assert_allclose(cloud.points_m, finite, atol=1e-6)


def test_npz_colours_and_transform(tmp_path: Path) -> None:
    """Colours survive loading, and T_world_cloud moves the points by the analytic rigid motion."""
    pts = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    path = tmp_path / "c.npz"
    np.savez(path, points=pts, colors=np.array([[255, 0, 0], [0, 0, 255]]))
    T = parse_cloud_to_base("0.5 0 1.0 0 0 90 deg")  # yaw 90°: x → y
    cloud = load_cloud(path, T_world_cloud=T)
    np.testing.assert_allclose(cloud.points_m, [[0.5, 1.0, 1.0], [-1.5, 0.0, 1.0]], atol=1e-12)
    assert cloud.colors_rgb is not None
    np.testing.assert_array_equal(cloud.colors_rgb, [[255, 0, 0], [0, 0, 255]])
    assert cloud.frame == "world"


def test_kinect_scan_loads(shared_dir: Path) -> None:
    """The real 640×480 Kinect scan loads with colours, NaNs dropped, all returns within the Kinect's 0.4–4 m."""
    cloud = load_cloud(shared_dir / KINECT)
    assert 0.5 * 640 * 480 < len(cloud) < 640 * 480
    assert cloud.colors_rgb is not None
    z = cloud.points_m[:, 2]
    assert z.min() > 0.4
    assert z.max() < 4.0


def test_parse_rpy_matches_urdf_convention() -> None:
    """'x y z roll pitch yaw' gives R = Rz(yaw)·Ry(pitch)·Rx(roll): a camera optical frame to base rotation."""
    # Optical frame (z fwd, x right, y down) to a base (x fwd, y left, z up): rpy = (−90°, 0, −90°).
    T = parse_cloud_to_base("0.1, 0, 1.2, -1.5707963267948966, 0, -1.5707963267948966")
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # optical z → base x
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # optical x → base −y
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # optical y → base −z
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.0, 1.2])
    np.testing.assert_allclose(parse_cloud_to_base("0.1 0 1.2 -90 0 -90 deg"), T, atol=1e-12)


def test_parse_accepts_a_matrix() -> None:
    """Sixteen numbers are read as a row-major rigid 4x4 matrix."""
    T = np.eye(4)
    T[:3, 3] = (1, 2, 3)
    np.testing.assert_array_equal(parse_cloud_to_base(" ".join(map(str, T.ravel()))), T)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1 2 3", "has 3 numbers"),
        ("1 2 3 a b c", "does not parse"),
        ("", "has 0 numbers"),
        ("1 2 3 4 5 nan", "non-finite"),
        (" ".join(["2"] * 16), "not a rigid"),
    ],
)
def test_bad_transform_strings_name_the_string(text: str, match: str) -> None:
    """A transform that does not parse raises InputError quoting the string and the expected form."""
    with pytest.raises(InputError, match=match) as info:
        parse_cloud_to_base(text)
    assert repr(text) in str(info.value)


def test_bad_files_raise_cloud_error(tmp_path: Path) -> None:
    """Unknown format, missing file, empty and all-NaN clouds raise CloudError naming the file."""
    odd = tmp_path / "scan.las"
    odd.write_text("x")
    with pytest.raises(CloudError, match=r"scan\.las.*allowed: \.pcd, \.ply, \.xyz, \.npz"):
        load_cloud(odd)
    with pytest.raises(CloudError, match="no such"):
        load_cloud(tmp_path / "missing.pcd")
    empty = tmp_path / "empty.xyz"
    empty.write_text("")
    with pytest.raises(CloudError, match=r"empty\.xyz.*empty"):
        load_cloud(empty)
    nan = tmp_path / "nan.npz"
    np.savez(nan, points=np.full((10, 3), np.nan))
    with pytest.raises(CloudError, match=r"nan\.npz.*all 10 points are NaN"):
        load_cloud(nan)


def test_voxel_downsample_keeps_one_point_per_voxel() -> None:
    """800 clusters of 10 coincident points, 5 cm apart, downsample with 2 cm voxels to exactly the 800 centres."""
    centres = np.stack(np.meshgrid(np.arange(40) * 0.05, np.arange(20) * 0.05, [0.3]), -1).reshape(-1, 3)
    down = voxel_downsample(Cloud(points_m=np.repeat(centres, 10, axis=0)), 0.02)
    assert len(down) == 800
    order = np.lexsort(down.points_m.T[::-1])
    np.testing.assert_allclose(down.points_m[order], centres[np.lexsort(centres.T[::-1])], atol=1e-12)
    with pytest.raises(InputError, match="voxel size"):
        voxel_downsample(Cloud(points_m=centres), 0.0)
