"""Tests of the voxel world model (surface offsets) and its occluder (shadow tests)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import trimesh

from app.exceptions import CloudError, InputError
from app.world.occluder import VoxelOccluder
from app.world.voxel_model import VoxelModel


def _plane(z_m: float, half_m: float = 0.4, step_m: float = 0.004) -> np.ndarray:
    g = np.arange(-half_m, half_m + 1e-9, step_m)
    x, y = np.meshgrid(g, g)
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, z_m)]


def _surface(mesh: trimesh.Trimesh, count: int) -> np.ndarray:
    return np.asarray(trimesh.sample.sample_surface(mesh, count, seed=0)[0])


def _box(center: tuple[float, float, float], extents: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def test_surface_offset_finds_a_plane_below() -> None:
    """From 8 cm above a plane at 0.72 m the offset straight down is 0.080 m (± 1 mm, finer than the voxel)."""
    model = VoxelModel.from_points(_plane(0.72))
    q = np.c_[np.random.default_rng(0).uniform(-0.35, 0.35, (500, 2)), np.full(500, 0.80)]
    off = model.surface_offset_m(q, (0, 0, -1))
    np.testing.assert_allclose(off, 0.08, atol=1e-3)


def test_surface_offset_along_a_slant() -> None:
    """Along a 45° slant the distance to a plane 0.1 m below is 0.1·√2 m, to within 1.5 voxels (never beyond it)."""
    model = VoxelModel.from_points(_plane(0.0))
    q = np.c_[np.random.default_rng(1).uniform(-0.2, 0.2, (200, 2)), np.full(200, 0.1)]
    off = model.surface_offset_m(q, (1, 0, -1))
    assert np.all(off <= 0.1 * np.sqrt(2) + 1e-3)
    assert np.all(off >= 0.1 * np.sqrt(2) - 0.015)


def test_surface_offset_sees_objects_above_and_nothing_beyond() -> None:
    """A box top 5 cm above the query height is a −0.05 m offset; past the range or the cloud's edge it is NaN."""
    box = _surface(_box((0.0, 0.0, 0.775), (0.2, 0.2, 0.11)), 40000)
    model = VoxelModel.from_points(np.vstack([_plane(0.72), box]))
    off = model.surface_offset_m([[0.0, 0.0, 0.78], [0.3, 0.3, 0.78], [2.0, 0.0, 0.78]], (0, 0, -1), start_above_m=0.1)
    assert off[0] == pytest.approx(-0.05, abs=1.5e-3)
    assert off[1] == pytest.approx(0.06, abs=1e-3)
    assert np.isnan(off[2])
    assert np.isnan(model.surface_offset_m([[0.3, 0.3, 0.78]], (0, 0, -1), max_range_m=0.03)[0])


def test_occupancy_lookup() -> None:
    """A point of the cloud lies in an occupied voxel; a point 5 cm off the plane does not."""
    model = VoxelModel.from_points(_plane(0.5), resolution_m=0.02)
    assert model.is_occupied([[0.1, 0.1, 0.5]])[0]
    assert not model.is_occupied([[0.1, 0.1, 0.55]])[0]
    assert model.occupied_count == pytest.approx((0.8 / 0.02) ** 2, rel=0.06)


def test_boundary_mesh_counts_exposed_faces() -> None:
    """Two adjacent voxels expose 10 faces (20 triangles), all on the block's outer surface."""
    model = VoxelModel.from_points([[0.005, 0.005, 0.005], [0.015, 0.005, 0.005]])
    vertices, faces, owners = model.boundary_mesh()
    assert owners.shape == (10,)
    assert faces.shape == (20, 3)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(2 * 0.01 * 0.02 * 2 + 2 * 0.01 * 0.01, rel=1e-5)  # a 2 × 1 × 1 cm box


def test_a_surface_does_not_shadow_itself() -> None:
    """Every point of a noisy plane sees lamps above it at 25°–90° elevation."""
    rng = np.random.default_rng(2)
    plane = _plane(0.72)
    plane[:, 2] += rng.normal(0.0, 0.003, plane.shape[0])  # sensor noise, σ = 3 mm
    occ = VoxelOccluder(VoxelModel.from_points(plane))
    pts = plane[rng.choice(plane.shape[0], 2000, replace=False)]
    pts = pts[np.all(np.abs(pts[:, :2]) < 0.3, axis=1)]
    elev = np.deg2rad([25.0, 45.0, 70.0, 90.0])
    lamps = np.c_[0.3 * np.cos(elev), np.zeros(4), 0.72 + 0.3 * np.sin(elev)]
    lamps = np.vstack([lamps, lamps * [-1, 1, 1]])
    for p in pts[:50]:
        assert occ.visible(lamps + p * [1, 1, 0], p[None]).all()


def test_an_object_casts_a_shadow() -> None:
    """A 10 cm cube between a lamp and a table point shadows it; moving the lamp overhead lights it."""
    cube = _surface(_box((0.0, 0.0, 0.77), (0.1, 0.1, 0.1)), 30000)
    occ = VoxelOccluder(VoxelModel.from_points(np.vstack([_plane(0.72), cube])))
    point = np.array([[0.1, 0.0, 0.72]])
    assert not occ.visible([[-0.2, 0.0, 0.9]], point)[0, 0]  # ray passes through the cube
    assert occ.visible([[0.1, 0.0, 1.02]], point)[0, 0]
    assert occ.visible([[0.3, 0.0, 0.9]], point)[0, 0]


def test_nothing_reaches_under_an_overhang() -> None:
    """Points 5 cm below the middle of a 30 × 30 cm shelf see no lamp above it."""
    shelf = _plane(0.77, half_m=0.15, step_m=0.003)
    occ = VoxelOccluder(VoxelModel.from_points(np.vstack([_plane(0.72), shelf])))
    pts = np.array([[0.0, 0.0, 0.72], [0.05, -0.03, 0.72]])
    lamps = np.c_[np.random.default_rng(3).uniform(-0.1, 0.1, (20, 2)), np.full(20, 1.0)]
    assert not occ.visible(lamps, pts).any()


@pytest.mark.parametrize("ray_caster", ["grid", "embree"])
def test_horizon_shortcut_matches_the_full_walk(ray_caster: str) -> None:
    """Cluttered scene: horizons + blocker memory (grid) or + Embree agree with walking every segment.

    The grid path must agree exactly; Embree on the voxels' faces may differ on rays grazing a voxel
    edge (≤ 1e-4 of pairs).
    """
    rng = np.random.default_rng(4)
    things = [_plane(0.72)] + [
        _surface(_box((*rng.uniform(-0.3, 0.3, 2), 0.72 + h / 2), (*rng.uniform(0.03, 0.15, 2), h)), 8000)
        for h in rng.uniform(0.03, 0.2, 6)
    ]
    model = VoxelModel.from_points(np.vstack(things))
    occ = VoxelOccluder(model, ray_caster=ray_caster)  # type: ignore[arg-type]
    cloud = np.vstack(things)
    pts = cloud[rng.choice(cloud.shape[0], 3000, replace=False)]
    lamps = np.c_[rng.uniform(-0.4, 0.4, (30, 2)), rng.uniform(0.8, 1.2, 30)]
    allowed = 0.0 if ray_caster == "grid" else 1e-4
    fast, exact = occ.visible(lamps, pts), occ.visible_exact(lamps, pts)
    assert 0.02 < 1 - exact.mean() < 0.5  # the scene does shadow
    assert np.count_nonzero(fast != exact) <= allowed * fast.size
    for centre in lamps[:10]:  # the accumulator's calls: 24 sub-steps 2 mm apart, along a pass
        for step in range(3):
            chunk = centre + np.outer(np.arange(24) * 0.002 + step * 0.048, [1.0, 0.3, 0.0])
            fast, exact = occ.visible(chunk, pts), occ.visible_exact(chunk, pts)
            assert np.count_nonzero(fast != exact) <= allowed * fast.size


def test_concurrent_callers_get_exact_answers() -> None:
    """Two threads asking about new points at once (the web app's two maps) both get the exact answer."""
    rng = np.random.default_rng(5)
    cube = _surface(_box((0.0, 0.0, 0.77), (0.1, 0.1, 0.1)), 20000)
    cloud = np.vstack([_plane(0.72), cube])
    occ = VoxelOccluder(VoxelModel.from_points(cloud))
    batches = [cloud[rng.choice(cloud.shape[0], 2000, replace=False)] for _ in range(8)]
    lamps = np.c_[rng.uniform(-0.2, 0.2, (24, 2)), np.full(24, 1.0)]
    results: dict[int, np.ndarray] = {}

    def work(i: int) -> None:
        results[i] = occ.visible(lamps, batches[i])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(batches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, pts in enumerate(batches):
        np.testing.assert_array_equal(results[i], occ.visible_exact(lamps, pts))


def test_bad_inputs() -> None:
    """Empty or all-NaN clouds, a zero resolution and a too-large extent raise clear errors."""
    with pytest.raises(CloudError, match="no finite point"):
        VoxelModel.from_points(np.full((5, 3), np.nan))
    with pytest.raises(CloudError, match="no finite point"):
        VoxelModel.from_points(np.zeros((0, 3)))
    with pytest.raises(InputError, match="resolution"):
        VoxelModel.from_points(_plane(0.0), resolution_m=0.0)
    with pytest.raises(CloudError, match="crop it with bounds_m"):
        VoxelModel.from_points([[0, 0, 0], [50.0, 50.0, 5.0]])
    model = VoxelModel.from_points([[0, 0, 0], [50.0, 50.0, 5.0]], bounds_m=[[-1, -1, -1], [1, 1, 1]])
    assert model.occupied_count == 1
