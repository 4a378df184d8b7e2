"""What the page is given to draw: the display cloud's point budget and the robot's matte materials."""

from __future__ import annotations

import json
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from app.exceptions import InputError
from app.robot.kinematics import DEFAULT_URDF
from app.ui.scene_view import matte_urdf
from app.ui.server import DISPLAY_MIN_VOXEL_M, display_cloud
from app.world.cloud import Cloud


def _square(side_m: float, step_m: float) -> Cloud:
    """A flat square of points on a regular grid, z = 0."""
    u = np.arange(0.0, side_m + step_m / 2, step_m)
    uu, vv = np.meshgrid(u, u)
    pts = np.column_stack([uu.ravel(), vv.ravel(), np.zeros(uu.size)])
    return Cloud(points_m=pts, colors_rgb=np.full(pts.shape, 128, np.uint8))


def test_small_cloud_is_drawn_at_the_finest_voxel() -> None:
    """A 20 cm square at 5 mm: one point per 1.5 cm voxel, about (0.2 / 0.015)² = 178 of them."""
    down, voxel_m = display_cloud(_square(0.20, 0.005), max_points=20_000)
    assert voxel_m == DISPLAY_MIN_VOXEL_M
    assert (0.2 / 0.015) ** 2 * 0.8 < len(down.points_m) < (0.2 / 0.015 + 2) ** 2


def test_big_cloud_is_coarsened_to_the_point_budget() -> None:
    """A 60 cm square at 3 mm (40 401 points) under a 500-point budget: the first 15 % step that fits.

    A square of side L in voxels of edge v occupies about (L / v)² of them, so 500 points need v ≈ 2.7 cm.
    """
    cloud = _square(0.60, 0.003)
    down, voxel_m = display_cloud(cloud, max_points=500)
    assert len(down.points_m) <= 500
    steps = np.log(voxel_m / DISPLAY_MIN_VOXEL_M) / np.log(1.15)
    assert steps == pytest.approx(round(steps), abs=1e-9)
    assert 0.6 / voxel_m == pytest.approx(np.sqrt(len(down.points_m)), abs=2.0)
    finer, _ = display_cloud(cloud, max_points=10**9, min_voxel_m=voxel_m / 1.15)
    assert len(finer.points_m) > 500  # one step finer would not have fitted
    assert 0.023 < voxel_m < 0.032


def test_display_cloud_rejects_a_bad_budget() -> None:
    """No points, or a voxel of 0 m, is a clear input error naming the value."""
    with pytest.raises(InputError, match="max_points=0"):
        display_cloud(_square(0.1, 0.01), max_points=0)
    with pytest.raises(InputError, match=r"got 0\.0"):
        display_cloud(_square(0.1, 0.01), min_voxel_m=0.0)


def test_robot_links_get_their_urdf_colour_as_a_matte_material() -> None:
    """Each link keeps its URDF material's colour, as a non-metal; the GLB the page loads says so.

    glTF's default material is fully metallic (metallicFactor 1), which without an environment map
    renders black: the links must carry metallicFactor 0.
    """
    root = ET.parse(DEFAULT_URDF).getroot()
    urdf_rgba = np.array(
        [m.find("color").get("rgba").split() for m in root.iter("material") if m.find("color") is not None],  # type: ignore[union-attr]
        float,
    )
    urdf = matte_urdf(DEFAULT_URDF)
    materials = [mesh.visual.material for mesh in urdf.scene.geometry.values()]
    got = np.unique([np.asarray(m.baseColorFactor, float) / 255.0 for m in materials], axis=0)
    gap = np.abs(got[:, None, :] - urdf_rgba[None, :, :]).max(axis=2).min(axis=1)
    assert np.all(gap <= 1 / 255)  # every link colour is one of the file's materials (to 8 bits)
    assert len(got) >= 4  # white, dark, blue, lamp, ...
    assert all(m.metallicFactor == 0.0 for m in materials)
    glb = next(iter(urdf.scene.geometry.values())).export(file_type="glb")
    json_len = struct.unpack("<I", glb[12:16])[0]
    gltf = json.loads(glb[20 : 20 + json_len])
    assert gltf["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] == 0.0
