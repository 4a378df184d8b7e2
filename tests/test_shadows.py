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
GRID = np.arange(-0.25, 0.25 + 1e-9, 0.0025)
"""Lamp positions ±0.25 m round the point, 2.5 mm apart. The lit fraction is an integral over the lamp's positions;
on a 1 cm grid its quadrature alone is off by up to 0.02 (the exact meshes' fraction 5 mm from the box's +y wall:
0.685 on 1 cm, 0.671 on 2.5 mm, 0.665 on 1.25 mm), and at 2 cm a whole row of lamps 5 cm out lies exactly on the
shadow line of the box's 12 cm top edge (0.02 × 0.30 / 0.12 = 0.05): 0.022 of the beam decided by a tangent ray."""
DISTANCES_M = (0.002, 0.005, 0.01, 0.02, 0.04)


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


def _around(scene: Scene, d: float) -> dict[str, list[np.ndarray]]:
    """Table points d from every wall: each side of the box (5 along it) and the mug (every 30°)."""
    p = scene.demo.params  # type: ignore[attr-defined]
    z = scene.demo.table_top_z_m  # type: ignore[attr-defined]
    bx, by = p.box_xy_m
    hx, hy = p.box_size_m[0] / 2, p.box_size_m[1] / 2
    mx, my = p.mug_xy_m
    r = p.mug_radius_m
    along = (-0.8, -0.4, 0.0, 0.4, 0.8)
    return {
        "box -x": [np.array([bx - hx - d, by + o * hy, z]) for o in along],
        "box +x": [np.array([bx + hx + d, by + o * hy, z]) for o in along],
        "box -y": [np.array([bx + o * hx, by - hy - d, z]) for o in along],
        "box +y": [np.array([bx + o * hx, by + hy + d, z]) for o in along],
        "mug": [
            np.array([mx + (r + d) * np.cos(a), my + (r + d) * np.sin(a), z]) for a in np.radians(range(0, 360, 30))
        ],
    }


@pytest.fixture(scope="module")
def lit_table(demo: Scene) -> dict[float, list[tuple[str, np.ndarray, float, float]]]:
    """(side, point, ours, exact) lit fractions of every point round the box and the mug, by distance."""
    exact = _exact(exact_raycasting_scene(demo))
    return {
        d: [(name, q, _lit_fraction(q, demo.occluder.visible), _lit_fraction(q, exact))
            for name, points in _around(demo, d).items() for q in points]
        for d in DISTANCES_M
    }  # fmt: skip


def _seen(scene: Scene, points: list[np.ndarray]) -> list[np.ndarray]:
    """The points the camera saw: a cloud point within 4 mm (table behind an object from the camera is not)."""
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]

    dist, _ = cKDTree(scene.cloud.points_m).query(np.array(points))
    return [q for q, e in zip(points, dist, strict=True) if e < 0.004]


@pytest.mark.parametrize("d", DISTANCES_M)
def test_never_brighter_than_exact_meshes_on_any_side(demo: Scene, lit_table, d: float) -> None:
    """On every side of the box and around the mug: never brighter than truth + 0.05.

    The survey round the table (app/job/scene.py DEMO_SURVEY_POSES) sees the table on every side of both: all
    5 × 4 + 12 points are checked (from the start pose alone 11–16 of them were hidden behind the objects).
    Measured: worst +0.025 (at 2 mm, the mug beside its handle).
    """
    seen = {tuple(q) for q in _seen(demo, [q for _, q, _, _ in lit_table[d]])}
    assert len(seen) == 32, len(seen)
    for name, point, ours, truth in lit_table[d]:
        assert ours <= truth + 0.05, (name, d, point, ours, truth)


@pytest.mark.parametrize(("d", "band"), [(0.005, 0.05), (0.01, 0.05), (0.02, 0.02), (0.04, 0.02)])
def test_lit_fraction_on_every_side_matches_exact_meshes(lit_table, d: float, band: float) -> None:
    """Beam-weighted lit fraction on every side of the box and round the mug against the exact meshes: issue 13.

    ±0.05 from 5 mm of the walls and ±0.02 from 2 cm.

    The TSDF fuses the survey's 8 frames per view (their noise averaged) in 2 mm voxels with 3 mm truncation.
    Measured (mesh − exact): 5 mm −0.045 … +0.017, 1 cm −0.031 … +0.013, 2 cm −0.005 … +0.015, 4 cm −0.001 …
    +0.004; nearer, at 2 mm, −0.081 … +0.025 (the walls' faces stand up to 2 mm out near the top). With one frame
    per view (4 mm voxels, 10 mm truncation, on a 1 cm lamp grid): 5 mm −0.21, 1 cm −0.12, 2 cm −0.029
    (docs/world.md).
    """
    for name, point, ours, truth in lit_table[d]:
        assert ours == pytest.approx(truth, abs=band), (name, d, point, ours, truth)


def test_unseen_side_of_the_box_is_not_brighter_than_truth(demo: Scene) -> None:
    """The box's −y side gave no return (77–79° incidence): its feet are not brighter than the exact meshes."""
    exact = _exact(exact_raycasting_scene(demo))
    p = demo.demo.params  # type: ignore[attr-defined]
    z = demo.demo.table_top_z_m  # type: ignore[attr-defined]
    bx, by = p.box_xy_m
    # The back half of that side, where unknown space counted free made it 0.14–0.22 too bright.
    for o in (0.4, 0.8):
        for d in (0.002, 0.005, 0.01):
            point = np.array([bx + o * p.box_size_m[0] / 2, by - p.box_size_m[1] / 2 - d, z])
            truth = _lit_fraction(point, exact)
            assert _lit_fraction(point, demo.occluder.visible) <= truth + 0.05, (o, d)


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


def test_shortcut_does_not_depend_on_how_many_lamps_are_asked_at_once(demo: Scene) -> None:
    """One lamp at a time, a few, or a whole chunk: the same answers.

    (A lone lamp behind a point's own surface was once called lit by the whole-chunk ball test, which skipped
    the surface's own side.)
    """
    occ = demo.occluder
    assert isinstance(occ, MeshOccluder)
    rng = np.random.default_rng(1)
    z = demo.cloud.points_m[:, 2]
    near_objects = np.flatnonzero((z > 0.70) & (z < 0.86))
    pts = demo.cloud.points_m[rng.choice(near_objects, 400, replace=False)]
    lamps = np.c_[rng.uniform(0.45, 1.05, 48), rng.uniform(-0.6, 0.6, 48), np.full(48, 1.02)]
    exact = occ.visible_exact(lamps, pts)
    for group in (1, 3, 24, 48):
        ours = np.vstack([occ.visible(lamps[i : i + group], pts) for i in range(0, len(lamps), group)])
        assert np.sum(ours & ~exact) <= 1e-3 * exact.size, (group, int(np.sum(ours & ~exact)))
