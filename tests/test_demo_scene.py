"""Tests of the demo scene and the simulated Primesense depth camera."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.exceptions import InputError
from app.world.demo_scene import DemoSceneParams, SceneObject, build_demo_scene
from app.world.depth_camera import (
    DepthCameraParams,
    T_world_camera_from_pan_tilt,
    render_depth,
    scan_scene,
)

HEAD_PANS_RAD = (-0.5, 0.0, 0.5)


def _wall(distance_m: float, tilt_rad: float = 0.0) -> SceneObject:
    """A 6 × 6 m plane facing a camera at the origin looking along +z, at the given distance and tilt about y."""
    plane = trimesh.creation.box(extents=(6.0, 6.0, 0.01))
    T = trimesh.transformations.rotation_matrix(tilt_rad, (0, 1, 0))
    T[:3, 3] = (0.0, 0.0, distance_m + 0.005)
    return SceneObject(name="wall", mesh=plane.apply_transform(T), color_rgb=(200, 200, 200))


def test_table_dimensions() -> None:
    """The demo table is 1.2 × 0.6 m with its top surface at z = 0.72 m and its long side along y."""
    scene = build_demo_scene()
    (x0, y0, _), (x1, y1, z1) = scene.table_top_bounds_m
    assert (x1 - x0, y1 - y0, z1) == pytest.approx((0.6, 1.2, 0.72), abs=1e-9)
    assert x0 == pytest.approx(0.45, abs=1e-9)
    for name in ("mug", "box"):
        assert scene.object(name).bounds_m[0, 2] == pytest.approx(0.72, abs=1e-9)


def test_field_of_view_matches_the_makers_simulator() -> None:
    """A focal length of 554.25 px on 640 px gives the Fetch simulator's 60° × 47° field of view."""
    h, v = DepthCameraParams().fov_rad
    assert np.rad2deg(h) == pytest.approx(60.0, abs=0.01)
    assert np.rad2deg(v) == pytest.approx(46.8, abs=0.1)


def test_noise_free_returns_lie_on_the_meshes() -> None:
    """Without noise every return lies on a scene surface (closest-point distance < 0.1 mm)."""
    scene = build_demo_scene()
    frame = render_depth(scene, T_world_camera_from_pan_tilt(), camera=DepthCameraParams(noise=False))
    pts = frame.cloud_world().points_m
    sample = pts[np.random.default_rng(0).choice(len(pts), 2000, replace=False)]
    _, dist, _ = trimesh.proximity.closest_point(scene.combined_mesh(), sample)
    assert np.max(dist) < 1e-4


def test_depth_noise_follows_nguyen_2012() -> None:
    """On a wall at 1.5 m the depth noise σ is Nguyen et al.'s 0.0012 + 0.0019·(1.5−0.4)² m, unbiased."""
    frame = render_depth([_wall(1.5)], np.eye(4), seed=3)
    z = frame.depth_m[np.isfinite(frame.depth_m)]
    expected_sigma = 0.0012 + 0.0019 * 1.1**2
    assert np.std(z) == pytest.approx(expected_sigma, rel=0.03)
    assert np.mean(z) == pytest.approx(1.5, abs=2e-4)


def test_range_limits() -> None:
    """A wall nearer than 0.35 m or farther than 4 m gives no return; one at 2 m fills ≥ 99 % of the image."""
    for d, expect_any in ((0.30, False), (4.5, False), (2.0, True)):
        frame = render_depth([_wall(d)], np.eye(4), seed=0)
        frac = frame.valid.mean()
        assert (frac > 0.99) if expect_any else (frac == 0.0), (d, frac)


def test_grazing_surfaces_give_no_return() -> None:
    """A wall seen at 80° incidence (the image's central columns) returns nothing; at 50° it returns."""
    grazing = render_depth([_wall(1.5, np.deg2rad(80.0))], np.eye(4), seed=0)
    oblique = render_depth([_wall(1.5, np.deg2rad(50.0))], np.eye(4), seed=0)
    assert grazing.valid[:, 310:331].sum() == 0
    assert oblique.valid[:, 310:331].mean() > 0.99


def test_depth_edges_lose_the_far_side() -> None:
    """Beside a box 1 m in front of a wall at 2 m, the wall pixels next to the box's edge are missing."""
    box = SceneObject(
        name="box",
        mesh=trimesh.creation.box(
            extents=(0.4, 0.4, 0.1), transform=trimesh.transformations.translation_matrix((0, 0, 1.0))
        ),
        color_rgb=(1, 2, 3),
    )
    frame = render_depth([box, _wall(2.0)], np.eye(4), camera=DepthCameraParams(noise=False, dropout_fraction=0.0))
    row = frame.depth_m[240]
    box_cols = np.flatnonzero(row < 1.5)
    left, right = box_cols.min(), box_cols.max()
    assert np.isnan(row[left - 1])
    assert np.isnan(row[right + 1])
    assert row[left - 3] == pytest.approx(2.0, abs=1e-3)


def test_same_seed_same_frame() -> None:
    """The simulated sensor is deterministic with a seed and changes with it."""
    scene = build_demo_scene()
    T = T_world_camera_from_pan_tilt()
    a, b = render_depth(scene, T, seed=7), render_depth(scene, T, seed=7)
    c = render_depth(scene, T, seed=8)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert not np.array_equal(np.nan_to_num(a.depth_m), np.nan_to_num(c.depth_m))


def test_three_head_pans_see_the_table_top() -> None:
    """Three head pans from 1.1 m see ≥ 85 % of the table top's 1 cm cells (the rest is under/behind objects)."""
    scene = build_demo_scene()
    cloud = scan_scene(scene, [T_world_camera_from_pan_tilt(pan_rad=a) for a in HEAD_PANS_RAD], seed=0)
    p = cloud.points_m
    top = np.abs(p[:, 2] - 0.72) < 0.01
    i = np.floor((p[top, 0] - 0.45) / 0.01).astype(int)
    j = np.floor((p[top, 1] + 0.6) / 0.01).astype(int)
    ok = (i >= 0) & (i < 60) & (j >= 0) & (j < 120)
    seen = np.zeros((60, 120), bool)
    seen[i[ok], j[ok]] = True
    assert seen.mean() > 0.85
    assert cloud.colors_rgb is not None


def test_bad_inputs_raise() -> None:
    """A non-rigid camera pose and an object off the table are rejected with InputError."""
    with pytest.raises(InputError, match="T_world_camera"):
        render_depth(build_demo_scene(), np.diag([2.0, 1, 1, 1]))
    with pytest.raises(InputError, match="mug"):
        DemoSceneParams(mug_xy_m=(2.0, 0.0))
