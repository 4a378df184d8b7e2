"""Tests of snap-to-surface and automatic corners, on the simulated demo scan and the real Kinect scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.exceptions import CloudError
from app.formats.lamp_files import load_lamp
from app.planning.coverage import CoverageParams, plan_coverage
from app.planning.region import make_region
from app.planning.surface_samples_3d import surface_samples_on_cloud
from app.world.cloud import Cloud
from app.world.cloud_io import load_cloud, parse_cloud_to_base
from app.world.demo_scene import build_demo_scene
from app.world.depth_camera import T_world_camera_from_pan_tilt, scan_scene
from app.world.occluder import VoxelOccluder
from app.world.surface_helpers import auto_corners, find_horizontal_surface, snap_to_surface
from app.world.voxel_model import VoxelModel

KINECT = Path("data/pointclouds/milk_cartoon_all_small_clorox.pcd")
# A plausible mounting of the Kinect (1.2 m up, looking along +x, 35° down): brings the scan into a
# z-up frame; the tests below check only what holds for any such mounting.
KINECT_TO_BASE = "0 0 1.2 -125 0 -90 deg"


@pytest.fixture(scope="module")
def demo_cloud() -> Cloud:
    """The demo scene seen by three head pans, seed 0."""
    scene = build_demo_scene()
    return scan_scene(scene, [T_world_camera_from_pan_tilt(pan_rad=a) for a in (-0.5, 0.0, 0.5)], seed=0)


def _same_rectangle(corners: np.ndarray, truth: np.ndarray, tol_m: float) -> None:
    """Corners equal the truth's up to their order (each within tol_m of one true corner)."""
    d = np.linalg.norm(corners[:, None, :] - truth[None, :, :], axis=2)
    assert sorted(np.argmin(d, axis=1).tolist()) == [0, 1, 2, 3]
    assert np.max(np.min(d, axis=1)) < tol_m


def test_auto_corners_find_the_demo_table_inset_by_2_cm(demo_cloud: Cloud) -> None:
    """--corners auto gives the 1.2 × 0.6 m table top at z = 0.72 m inset by 2 cm, to within 6 mm."""
    truth = np.array([[0.47, -0.58, 0.72], [1.03, -0.58, 0.72], [1.03, 0.58, 0.72], [0.47, 0.58, 0.72]])
    _same_rectangle(auto_corners(demo_cloud), truth, 0.006)


def test_snap_on_the_table_and_on_the_box(demo_cloud: Cloud) -> None:
    """A click on the table snaps to the table's corners; a click on the box top to the box top's (1 cm inset)."""
    table = snap_to_surface(demo_cloud, [0.9, -0.1, 0.72])
    truth = np.array([[0.47, -0.58, 0.72], [1.03, -0.58, 0.72], [1.03, 0.58, 0.72], [0.47, 0.58, 0.72]])
    _same_rectangle(table.corners_m, truth, 0.006)
    assert table.normal[2] > np.cos(np.deg2rad(1.0))
    assert table.rms_m < 0.004
    box = snap_to_surface(demo_cloud, [0.78, 0.22, 0.84], margin_m=0.01)
    box_truth = np.array([[0.71, 0.18, 0.84], [0.85, 0.18, 0.84], [0.85, 0.26, 0.84], [0.71, 0.26, 0.84]])
    _same_rectangle(box.corners_m, box_truth, 0.006)


def test_corners_are_counter_clockwise_seen_from_above(demo_cloud: Cloud) -> None:
    """The proposed corners run counter-clockwise seen from the normal's side (positive signed area)."""
    c = auto_corners(demo_cloud)
    x, y = c[:, 0], c[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(0.56 * 1.16, rel=0.02)


def test_no_surface_errors() -> None:
    """Only floor, only a steep board, or a click in empty space raise CloudError saying what was searched."""
    g = np.stack(np.meshgrid(np.arange(0, 2, 0.01), np.arange(-1, 1, 0.01)), -1).reshape(-1, 2)
    floor = np.c_[g, np.zeros(len(g))]
    with pytest.raises(CloudError, match=r"no surface found: only 0 cloud points lie between z = 0\.2"):
        auto_corners(floor)
    a = np.deg2rad(30.0)
    board = np.c_[0.5 + g[:, 0] * 0.3 * np.cos(a), g[:, 1] * 0.3, 0.7 + g[:, 0] * 0.3 * np.sin(a)]
    with pytest.raises(CloudError, match="no roughly horizontal surface"):
        auto_corners(board)
    with pytest.raises(CloudError, match="click on the surface itself"):
        snap_to_surface(floor, [1.0, 0.0, 1.5])
    small = np.stack(np.meshgrid(np.arange(-0.02, 0.02, 0.002), np.arange(-0.02, 0.02, 0.002)), -1).reshape(-1, 2)
    with pytest.raises(CloudError, match="too small"):
        snap_to_surface(np.c_[small, np.zeros(len(small))], [0.0, 0.0, 0.0], margin_m=0.02)


def test_kinect_table_is_found_planned_and_dosed(shared_dir: Path) -> None:
    """Kinect scan: table plane found, a region on it planned and dosed; occlusion leaves shadowed points short.

    The plane holds most returns (rms < 4 mm), objects stand on it and the camera is above it; the
    planned pass doses ≥ 95 % of the region's table points to D_req without occlusion, and with the voxel
    occluder never more, and short at more points (the objects' shadows).
    """
    T = parse_cloud_to_base(KINECT_TO_BASE)
    cloud = load_cloud(shared_dir / KINECT, T_world_cloud=T)
    patch = find_horizontal_surface(cloud)
    assert patch.rms_m < 0.004
    assert patch.inlier_count > 0.5 * len(cloud)
    camera_height_m = float((T[:3, 3] - patch.origin_m) @ patch.normal)
    assert 0.3 < camera_height_m < 1.5
    region_all = make_region(patch.corners_m)
    h_all = region_all.plane.to_plane(cloud.points_m)[:, 2]
    assert np.count_nonzero((h_all > 0.03) & (h_all < 0.4)) > 2000  # the milk carton, the bottle
    # A 0.5 × 0.4 m region on the table around the plane's centre, dosed to 30 J/m².
    u, v = region_all.plane.to_plane(patch.origin_m[None])[0, :2]
    uv = np.array([[u - 0.25, v - 0.2], [u + 0.25, v - 0.2], [u + 0.25, v + 0.2], [u - 0.25, v + 0.2]])
    region = make_region(region_all.plane.to_world(uv))
    surface = surface_samples_on_cloud(cloud, region, viewpoint_m=T[:3, 3])
    h = region.plane.to_plane(surface.points_m)[:, 2]
    table = np.abs(h) < 0.01
    assert table.sum() > 3000
    assert np.mean(surface.normals[table] @ patch.normal > 0.9) > 0.95  # they face up, towards the camera
    lamp = load_lamp("seed-flashlight")
    plan = plan_coverage(region, lamp, 30.0, CoverageParams())
    open_acc = DoseAccumulator(lamp, surface)
    open_acc.add_path(plan.path)
    occ_acc = DoseAccumulator(lamp, surface, occluder=VoxelOccluder(VoxelModel.from_points(cloud.points_m)))
    occ_acc.add_path(plan.path)
    open_dose, occ_dose = open_acc.dose_j_per_m2, occ_acc.dose_j_per_m2
    assert np.mean(open_dose[table] >= 30.0) > 0.95
    assert np.all(occ_dose <= open_dose + 1e-9)
    assert np.count_nonzero(occ_dose[table] < 30.0) > np.count_nonzero(open_dose[table] < 30.0)
