"""A camera held at a view streams frames: fresh noise each frame, the fine TSDF settings once every pose has 8."""

from __future__ import annotations

import numpy as np
import pytest

from app.exceptions import InputError
from app.world.demo_scene import build_demo_scene
from app.world.depth_camera import DepthCameraParams, T_world_camera_from_pan_tilt, later_frames, scan_frames
from app.world.mesh_occluder import frames_per_pose, tsdf_settings_m


def test_later_frames_see_the_same_surfaces_with_fresh_noise() -> None:
    """Frames 1… of a view: the same returns within the sensor's noise, not the first frame's noise again."""
    scene = build_demo_scene()
    T = T_world_camera_from_pan_tilt()
    first = scan_frames(scene, T, seed=3)[0]
    later = list(later_frames(scene, T, 3, seed=3))
    again = list(later_frames(scene, T, 3, seed=3))
    assert len(later) == 2
    for f, g in zip(later, again, strict=True):  # a certificate is reproducible: same seed, same frames
        assert np.array_equal(f.depth_m, g.depth_m, equal_nan=True)
    both = np.isfinite(first.depth_m) & np.isfinite(later[0].depth_m)
    assert both.sum() > 0.5 * first.depth_m.size
    diff_m = later[0].depth_m[both] - first.depth_m[both]
    assert np.count_nonzero(diff_m) > 0.99 * diff_m.size  # fresh noise
    # Two independent draws of the Carmine's axial noise (a few mm at 0.5–1.5 m): their difference is centred
    # on 0 and its spread is √2 times one frame's, well under a centimetre.
    assert abs(float(np.median(diff_m))) < 2e-4
    assert 1e-4 < float(np.std(diff_m)) < 0.01
    with pytest.raises(InputError, match="frames per view must be ≥ 1; got 0"):
        list(later_frames(scene, T, 0))
    assert list(later_frames(scene, T, 1)) == []
    assert DepthCameraParams().noise


def test_fine_tsdf_settings_need_every_pose_held_for_8_frames() -> None:
    Ts = np.stack([T_world_camera_from_pan_tilt(pan_rad=a) for a in (-0.5, 0.0, 0.5)])
    assert frames_per_pose(Ts) == 1
    assert tsdf_settings_m(Ts) == (0.004, 0.010)
    held = np.concatenate([Ts] * 8)
    assert frames_per_pose(held) == 8
    assert tsdf_settings_m(held) == (0.002, 0.003)
    assert frames_per_pose(np.concatenate([held, Ts[:1]])) == 8  # the least-seen pose decides
    assert tsdf_settings_m(np.concatenate([held[:-1]])) == (0.004, 0.010)  # one pose with 7 frames
