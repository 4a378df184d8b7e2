"""The mesh occluder's surface normals on a scan from one robot pose: a flat table's point up (its truth)."""

from __future__ import annotations

import numpy as np
import pytest

from app.job.scene import DEMO_SURVEY_POSES, demo_camera_poses
from app.robot.kinematics import FetchKinematics
from app.world.demo_scene import build_demo_scene
from app.world.depth_camera import DepthCameraParams, scan_frames
from app.world.mesh_occluder import MeshOccluder, depth_image_from_points, occluder_from_depth


@pytest.fixture(scope="module")
def start_pose_occluder() -> MeshOccluder:
    """The occluder of the demo scanned from the robot's start pose only (three head pans, one place)."""
    scene = build_demo_scene()
    K = DepthCameraParams().K
    Ts = demo_camera_poses(FetchKinematics(), DEMO_SURVEY_POSES[:1])
    frames = scan_frames(scene, Ts, seed=0)
    depths = [depth_image_from_points(f.points_camera_m.reshape(-1, 3), K, f.depth_m.shape) for f in frames]
    return occluder_from_depth(depths, K, Ts)


def test_open_table_normals_face_up_when_seen_from_one_place(start_pose_occluder: MeshOccluder) -> None:
    """Far from the objects the table is flat: its snapped normals point up, also where it is seen at grazing angles.

    The TSDF's staircase leans a far table's normals ~30° away from the camera; turned to the camera at a
    cosine of 0 they flipped under the table (1.4 % of the table's samples; every lamp above those was
    "behind their own surface"). Only normals facing clearly away are turned now: 0.1 %.
    """
    demo = build_demo_scene()
    (x0, y0, _), (x1, y1, z) = demo.table_top_bounds_m
    xs, ys = np.meshgrid(np.arange(x0 + 0.03, x1 - 0.03, 0.01), np.arange(y0 + 0.03, y1 - 0.03, 0.01))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])
    for name in ("mug", "box"):
        lo, hi = demo.object(name).bounds_m
        gap = np.maximum(np.maximum(lo[:2] - pts[:, :2], pts[:, :2] - hi[:2]), 0.0)
        pts = pts[np.linalg.norm(gap, axis=1) > 0.05]  # beyond the objects and the space behind them up close
    normals = start_pose_occluder._snap(pts)[:, 3:]  # pyright: ignore[reportPrivateUsage]
    assert np.mean(normals[:, 2] < 0.0) < 0.004
    assert np.median(normals[:, 2]) > 0.9
