"""Shadows at object feet against the demo scene's exact meshes (issue 13): the mesh occluder's lit fraction."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from app.dose.irradiance import irradiance_w_per_m2
from app.formats.lamp_files import load_lamp
from app.job.scene import Scene, load_scene
from app.world.mesh_occluder import MeshOccluder
from tests.exact_demo import exact_raycasting_scene

LAMP_HEIGHT_M = 0.30
GRID = np.arange(-0.25, 0.2501, 0.01)


@pytest.fixture(scope="module")
def demo() -> Scene:
    """The demo scene as the simulated head camera sees it (noise included), with its mesh occluder."""
    scene = load_scene("demo")
    assert isinstance(scene.occluder, MeshOccluder)
    return scene




def _lit_fraction(point: np.ndarray, visible) -> float:
    """Share of the irradiance a straight-down lamp 0.30 m up puts on the point from a ±0.25 m grid, beam-weighted."""
    gx, gy = np.meshgrid(GRID, GRID)
    lamps = np.c_[point[0] + gx.ravel(), point[1] + gy.ravel(), np.full(gx.size, point[2] + LAMP_HEIGHT_M)]
    lamp = load_lamp("seed-flashlight")
    down = np.tile([0.0, 0.0, -1.0], (lamps.shape[0], 1))
    w = irradiance_w_per_m2(lamp, lamps, down, point[None], np.array([[0.0, 0.0, 1.0]]))[:, 0]
    return float(np.sum(w * visible(lamps, point[None])[:, 0]) / np.sum(w))


def _exact(rc: o3d.t.geometry.RaycastingScene):
    def visible(lamps: np.ndarray, pts: np.ndarray) -> np.ndarray:
        o = pts[0] + np.array([0.0, 0.0, 1e-6])
        rays = np.hstack([np.tile(o, (len(lamps), 1)), lamps - o]).astype(np.float32)
        return ~(rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() < 1.0)[:, None]  # pyright: ignore[reportCallIssue]

    return visible


def _feet(scene: Scene, d: float) -> dict[str, list[np.ndarray]]:
    """Table points d from the walls the camera saw: the box's front (−x) face, the mug's side."""
    p = scene.demo.params  # type: ignore[attr-defined]
    z = scene.demo.table_top_z_m  # type: ignore[attr-defined]
    bx, by = p.box_xy_m
    mx, my = p.mug_xy_m
    r = p.mug_radius_m
    return {
        "box": [np.array([bx - p.box_size_m[0] / 2 - d, by + o, z]) for o in (-0.03, 0.0, 0.03)],
        "mug": [np.array([mx + (r + d) * np.cos(a), my + (r + d) * np.sin(a), z]) for a in np.pi * np.array([1, 0.75, 1.25, 0.5])],
    }


@pytest.mark.parametrize("d", [0.002, 0.005, 0.01, 0.02, 0.04])
def test_lit_fraction_at_object_feet_matches_exact_meshes(demo: Scene, d: float) -> None:
    """Beam-weighted lit fraction at the box's and mug's feet: ±0.05 at ≥ 5 mm, ±0.02 at ≥ 2 cm, never > +0.05."""
    exact = _exact(exact_raycasting_scene(demo))
    for name, points in _feet(demo, d).items():
        for point in points:
            truth = _lit_fraction(point, exact)
            ours = _lit_fraction(point, demo.occluder.visible)
            assert ours <= truth + 0.05, (name, d, point, ours, truth)
            if d >= 0.02:
                assert ours == pytest.approx(truth, abs=0.02), (name, d, point)
            elif d >= 0.005:
                assert ours == pytest.approx(truth, abs=0.05), (name, d, point)


def test_voxel_occluder_is_the_fallback_without_frames(demo: Scene) -> None:
    """A scene from a cloud only (no depth frames) falls back to the voxel occluder."""
    import dataclasses

    from app.world.occluder import VoxelOccluder

    bare = Scene(name="cloud", cloud=demo.cloud)
    assert isinstance(bare.occluder, VoxelOccluder)
    assert dataclasses.replace(demo).depth_images_m is not None


def test_horizon_shortcut_matches_casting_every_pair(demo: Scene) -> None:
    """The occluder's horizon shortcut gives the same answers as ray casting every pair."""
    occ = demo.occluder
    assert isinstance(occ, MeshOccluder)
    rng = np.random.default_rng(0)
    pts = demo.cloud.points_m[rng.choice(len(demo.cloud), 3000, replace=False)]
    pts = pts[(pts[:, 2] > 0.7) & (pts[:, 2] < 0.9)]
    lamps = np.c_[rng.uniform(0.5, 1.0, 40), rng.uniform(-0.5, 0.5, 40), rng.uniform(0.8, 1.1, 40)]
    differ = occ.visible(lamps, pts) != occ.visible_exact(lamps, pts)
    assert differ.mean() <= 1e-3, differ.sum()
