"""The real surface's normals are turned towards the camera that saw them from the part of the scan in sight only.

``in_sight_of`` drops the scan points that can stand in no point's line of sight; the normals must come out the
same bit for bit as from the whole scan (the demo room: 940 000 points, ~9 % kept).
"""

from __future__ import annotations

import numpy as np
import pytest

from app.job.scene import load_scene
from app.planning.region import make_region
from app.planning.surface_samples_3d import in_sight_of
from app.world.surface_helpers import auto_corners
from app.world.viewpoints import normals_facing, seen_from


@pytest.fixture(scope="module")
def demo():
    scene = load_scene("demo")
    p = scene.cloud.points_m
    return scene, p[np.all(np.isfinite(p), axis=1)]


def test_normals_from_the_scan_in_sight_are_those_from_the_whole_scan(demo) -> None:
    """The whole table and patches dragged about it: the same normals, and the floor and walls left out."""
    scene, scan = demo
    corners = auto_corners(scene.cloud)
    rng = np.random.default_rng(7)
    for k in range(4):
        shift = np.zeros(3) if k == 0 else np.append(rng.normal(0.0, 0.1, 2), 0.0)
        scale = 1.0 if k == 0 else 0.4
        c = corners.mean(axis=0) + scale * (corners - corners.mean(axis=0)) + shift
        region = make_region(c)
        uvw = region.plane.to_plane(scan)
        near = (np.abs(uvw[:, 2]) < 0.3) & region.contains_uv(uvw[:, :2])
        pts = scan[near][::3]
        nrm = (
            np.tile(region.plane.normal, (pts.shape[0], 1))
            * np.where(rng.random(pts.shape[0]) < 0.5, 1.0, -1.0)[:, None]
        )
        keep = in_sight_of(pts, scene.viewpoint_m, scan)
        assert 0 < keep.sum() < 0.3 * scan.shape[0]
        assert np.array_equal(
            normals_facing(pts, nrm, scene.viewpoint_m, scan[keep]), normals_facing(pts, nrm, scene.viewpoint_m, scan)
        )


def test_a_scan_point_just_in_front_of_a_point_is_kept() -> None:
    """A scan point nearer to the eye on (almost) the same line of sight hides the point: it is kept.

    seen_from's answer is the same with the kept points only (against a scan of points all around).
    """
    eye = np.array([0.0, 0.0, 1.5])
    pts = np.array([[1.0, 0.0, 0.7], [1.2, 0.3, 0.7]])
    rng = np.random.default_rng(3)
    scan = rng.uniform([-3.0, -3.0, 0.0], [3.0, 3.0, 2.5], size=(20_000, 3))
    d = pts[0] - eye
    side = np.cross(d, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    blocker = eye + 0.6 * d + 0.001 * side  # 1 mm off the line of sight, 0.6 of the way
    scan = np.vstack([scan, blocker, pts])
    keep = in_sight_of(pts, eye, scan)
    assert keep[-3]
    assert keep[-2:].all()
    assert np.array_equal(seen_from(pts, eye, scan[keep]), seen_from(pts, eye, scan))
    assert not seen_from(pts, eye, scan)[0, 0]
