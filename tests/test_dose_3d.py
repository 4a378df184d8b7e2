"""3D dose on the actual surface: distance, incidence and occlusion, against geometry and the measured profile."""

from __future__ import annotations

import numpy as np
import pytest

from app.dose.accumulator import DoseAccumulator
from app.dose.lamp import Lamp
from app.exceptions import CloudError
from app.formats.lamp_files import load_lamp
from app.planning.region import make_region
from app.planning.surface_samples_3d import surface_samples_on_cloud
from app.world.demo_scene import build_demo_scene
from app.world.depth_camera import T_world_camera_from_pan_tilt, scan_scene
from app.world.occluder import VoxelOccluder
from app.world.voxel_model import VoxelModel

E0_AXIS_W_PER_M2 = 269.6
"""The seed flashlight's measured irradiance on its axis 0.30 m away: 26.96 mW/cm² (seed_lamp_profile_0.30m.csv)."""
TABLE_Z_M = 0.72
DOWN = np.array([0.0, 0.0, -1.0])
VIEW_M = np.array([-1.0, 0.0, 1.6])


@pytest.fixture(scope="module")
def lamp() -> Lamp:
    """The built-in seed flashlight (its measured 0.30 m profile)."""
    return load_lamp("seed-flashlight")


def _table(z_m: float = TABLE_Z_M, half_m: float = 0.3, step_m: float = 0.004) -> np.ndarray:
    g = np.arange(-half_m, half_m + 1e-9, step_m)
    x, y = np.meshgrid(g, g)
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, z_m)]


def _faces(center: tuple[float, float, float], extents: tuple[float, float, float], faces: str) -> np.ndarray:
    """A lattice on the named faces of a box ("+z", "-x", ...): the faces a camera at VIEW_M would see."""
    c, e = np.asarray(center), np.asarray(extents)
    out = []
    for f in faces.split():
        axis = "xyz".index(f[1])
        others = [a for a in range(3) if a != axis]
        g0 = np.arange(-e[others[0]] / 2, e[others[0]] / 2 + 1e-9, 0.004)
        g1 = np.arange(-e[others[1]] / 2, e[others[1]] / 2 + 1e-9, 0.004)
        a, b = np.meshgrid(g0, g1)
        p = np.zeros((a.size, 3))
        p[:, others[0]], p[:, others[1]] = a.ravel(), b.ravel()
        p[:, axis] = e[axis] / 2 * (1 if f[0] == "+" else -1)
        out.append(p + c)
    return np.vstack(out)


def _region(z_m: float = TABLE_Z_M, half_m: float = 0.25):
    return make_region([[-half_m, -half_m, z_m], [half_m, -half_m, z_m], [half_m, half_m, z_m], [-half_m, half_m, z_m]])


def _static_dose(lamp: Lamp, surface, lamp_m: np.ndarray, axis: np.ndarray, occluder=None) -> np.ndarray:
    """Dose of one lamp pose held for 1 s [J/m²] = irradiance [W/m²]."""
    acc = DoseAccumulator(lamp, surface, occluder=occluder)
    acc.add_samples([0.0, 1.0], [lamp_m, lamp_m], [axis, axis])
    return acc.dose_j_per_m2


def _nearest(points: np.ndarray, target: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(points - target, axis=1)))


def test_box_top_gets_the_inverse_square_more(lamp: Lamp) -> None:
    """A box top 0.10 m up, 0.20 m under the lamp, gets (0.30/0.20)² = 2.25× the table's on-axis dose."""
    cloud = np.vstack([_table(), _faces((0.1, 0.0, 0.77), (0.12, 0.12, 0.10), "+z -x")])
    surf = surface_samples_on_cloud(cloud, _region(), viewpoint_m=VIEW_M)
    top = _nearest(surf.points_m, np.array([0.1, 0.0, 0.82]))
    bare = _nearest(surf.points_m, np.array([-0.15, 0.1, TABLE_Z_M]))
    d_top = _static_dose(lamp, surf, surf.points_m[top] + [0, 0, 0.20], DOWN)[top]
    d_bare = _static_dose(lamp, surf, surf.points_m[bare] + [0, 0, 0.30], DOWN)[bare]
    assert d_bare == pytest.approx(E0_AXIS_W_PER_M2, rel=0.02)
    assert d_top == pytest.approx(E0_AXIS_W_PER_M2 * 2.25, rel=0.02)


def test_off_axis_lamp_leaves_a_shadow_band(lamp: Lamp) -> None:
    """A lamp beside a 10 cm box, tilted at it, lights the table around but not the band behind the box."""
    box_faces = _faces((0.0, 0.0, 0.77), (0.1, 0.1, 0.1), "+z -x -y +y")
    cloud = np.vstack([_table(), box_faces])
    surf = surface_samples_on_cloud(cloud, _region(), viewpoint_m=VIEW_M)
    occ = VoxelOccluder(VoxelModel.from_points(cloud))
    lamp_m = np.array([-0.15, 0.0, TABLE_Z_M + 0.30])
    axis = np.array([np.sin(np.deg2rad(30.0)), 0.0, -np.cos(np.deg2rad(30.0))])
    lit = _static_dose(lamp, surf, lamp_m, axis)
    shadowed = _static_dose(lamp, surf, lamp_m, axis, occluder=occ)
    p = surf.points_m
    on_table = np.abs(p[:, 2] - TABLE_Z_M) < 1e-3
    # Geometry: rays over the box's far top edge (x = 0.05, z = 0.82) reach the table at x = 0.15.
    band = on_table & (p[:, 0] > 0.06) & (p[:, 0] < 0.14) & (np.abs(p[:, 1]) < 0.03)
    beside = on_table & (p[:, 0] > 0.06) & (p[:, 0] < 0.14) & (np.abs(p[:, 1]) > 0.105) & (np.abs(p[:, 1]) < 0.13)
    assert band.sum() > 100
    assert np.all(lit[band] > 1.0)  # the beam reaches the band when nothing is in the way
    np.testing.assert_array_equal(shadowed[band], 0.0)
    assert np.all(lit[beside] > 0.5)
    np.testing.assert_allclose(shadowed[beside], lit[beside], rtol=1e-12)
    box_top = np.abs(p[:, 2] - 0.82) < 1e-3
    np.testing.assert_allclose(shadowed[box_top], lit[box_top], rtol=1e-12)  # the box top sees the lamp


def test_point_under_an_overhang_gets_nothing(lamp: Lamp) -> None:
    """Table points under a shelf 6 cm up get zero from a lamp above the shelf; points beyond it do not."""
    shelf = _faces((0.0, 0.0, TABLE_Z_M + 0.06), (0.2, 0.2, 0.004), "+z -z")
    cloud = np.vstack([_table(), shelf])
    surf = surface_samples_on_cloud(cloud, _region(), viewpoint_m=VIEW_M)
    occ = VoxelOccluder(VoxelModel.from_points(cloud))
    dose = _static_dose(lamp, surf, np.array([0.0, 0.0, TABLE_Z_M + 0.45]), DOWN, occluder=occ)
    p = surf.points_m
    on_table = np.abs(p[:, 2] - TABLE_Z_M) < 1e-3
    under = on_table & np.all(np.abs(p[:, :2]) < 0.06, axis=1)
    outside = on_table & (np.max(np.abs(p[:, :2]), axis=1) > 0.14) & (np.linalg.norm(p[:, :2], axis=1) < 0.2)
    assert under.sum() > 500
    np.testing.assert_array_equal(dose[under], 0.0)
    assert np.all(dose[outside] > 1.0)


def test_lower_table_gets_less_by_the_similarity_law(lamp: Lamp) -> None:
    """A table 5 cm below the fitted plane gets E0(r·0.3/0.35)·(0.3/0.35)² — on axis 0.735× the planned dose."""
    region = _region(TABLE_Z_M)  # the corners were marked 5 cm too high
    surf = surface_samples_on_cloud(_table(TABLE_Z_M - 0.05), region, max_below_m=0.1, viewpoint_m=VIEW_M)
    centre = _nearest(surf.points_m, np.array([0.0, 0.0, TABLE_Z_M - 0.05]))
    lamp_m = surf.points_m[centre] + [0.0, 0.0, 0.35]  # 0.30 m above the fitted plane
    dose = _static_dose(lamp, surf, lamp_m, DOWN)
    assert dose[centre] == pytest.approx(E0_AXIS_W_PER_M2 * (0.30 / 0.35) ** 2, rel=0.02)
    # Off axis: the measured profile (mW/cm² at 0.30 m) at r·h0/h, scaled by (h0/h)².
    profile_r = np.arange(0.0, 0.1651, 0.005)[:8]
    profile_e = np.array([26.96, 25.27, 21.61, 17.78, 16.46, 15.22, 13.34, 12.60]) * 10.0
    for r in (0.01, 0.02):
        k = _nearest(surf.points_m, surf.points_m[centre] + [r, 0.0, 0.0])
        rk = np.linalg.norm(surf.points_m[k, :2] - surf.points_m[centre, :2])
        expected = np.interp(rk * 0.30 / 0.35, profile_r, profile_e) * (0.30 / 0.35) ** 2
        assert dose[k] == pytest.approx(expected, rel=0.04)


def test_samples_cover_the_surface_with_their_areas() -> None:
    """Sample areas add up to the region (0.25 m²) on a bare table, and to the box's extra side area with a box."""
    bare = surface_samples_on_cloud(_table(), _region(), viewpoint_m=VIEW_M)
    assert bare.area_m2.sum() == pytest.approx(0.25, rel=0.03)
    np.testing.assert_allclose(bare.normals, np.tile([0.0, 0.0, 1.0], (bare.count, 1)), atol=1e-6)
    boxed = surface_samples_on_cloud(
        np.vstack([_table(), _faces((0.0, 0.0, 0.77), (0.1, 0.1, 0.1), "+z -x")]), _region(), viewpoint_m=VIEW_M
    )
    # Lattice: the table under the box is still in the cloud; the box adds its top and one side (0.02 m²).
    assert boxed.area_m2.sum() == pytest.approx(0.25 + 0.02, rel=0.08)
    q = boxed.points_m
    side = (np.abs(q[:, 0] + 0.05) < 1e-3) & (q[:, 2] > 0.74) & (q[:, 2] < 0.80) & (np.abs(q[:, 1]) < 0.03)
    np.testing.assert_allclose(boxed.normals[side], np.tile([-1.0, 0.0, 0.0], (side.sum(), 1)), atol=0.05)


def test_region_with_no_points_under_it() -> None:
    """A region away from the cloud raises CloudError naming the region's area."""
    far = make_region([[5, 5, 0.72], [5.2, 5, 0.72], [5.2, 5.2, 0.72], [5, 5.2, 0.72]])
    with pytest.raises(CloudError, match=r"no cloud point lies over the region \(0\.040 m²"):
        surface_samples_on_cloud(_table(), far)


def test_demo_box_is_dosed_on_top_and_shadows_the_table(lamp: Lamp) -> None:
    """Demo scan: a box top 0.18 m under the lamp gets (0.30/0.18)² × the table's dose; beside it, a shadow."""
    scene = build_demo_scene()
    Ts = [T_world_camera_from_pan_tilt(pan_rad=a) for a in (-0.5, 0.0, 0.5)]
    cloud = scan_scene(scene, Ts, seed=0)
    region = make_region(scene.table_top_corners_m + np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]]) * 0.02)
    surf = surface_samples_on_cloud(cloud, region, viewpoint_m=Ts[1][:3, 3])
    occ = VoxelOccluder(VoxelModel.from_points(cloud.points_m))
    bx, by = scene.params.box_xy_m
    p = surf.points_m
    top = _nearest(p, np.array([bx, by, 0.84]))
    d_top = _static_dose(lamp, surf, p[top] + [0, 0, 0.18], DOWN, occluder=occ)[top]
    table = _nearest(p, np.array([bx, by - 0.25, 0.72]))
    d_table = _static_dose(lamp, surf, p[table] + [0, 0, 0.30], DOWN, occluder=occ)[table]
    assert d_top / d_table == pytest.approx((0.30 / 0.18) ** 2, rel=0.1)
    # Lamp 0.2 m to the box's −y side, tilted 34° towards it: rays over the box's far top edge
    # (y = by + 0.05, z = 0.84) reach the table at y = by + 0.217.
    lamp_m = np.array([bx, by - 0.2, 1.02])
    axis = np.array([0.0, np.sin(0.6), -np.cos(0.6)])
    lit = _static_dose(lamp, surf, lamp_m, axis)
    dark = _static_dose(lamp, surf, lamp_m, axis, occluder=occ)
    on_table = np.abs(p[:, 2] - 0.72) < 0.01
    band = on_table & (p[:, 0] > bx - 0.04) & (p[:, 0] < bx - 0.005) & (p[:, 1] > by + 0.08) & (p[:, 1] < by + 0.15)
    assert band.sum() > 50
    assert np.all(lit[band] > 1.0)
    assert np.mean(dark[band] == 0.0) > 0.98


def test_voxel_means_are_each_voxels_mean_on_a_grid_fixed_to_the_world() -> None:
    """Each sample is the mean of the cloud points in its 5 mm voxel, the voxels at whole multiples of 5 mm."""
    from app.planning.surface_samples_3d import voxel_means

    rng = np.random.default_rng(7)
    p = rng.uniform([0.101, -0.2, 0.70], [0.2, -0.1, 0.75], size=(4000, 3))
    got = voxel_means(p, 0.005)
    cells = {tuple(c) for c in np.floor(p / 0.005).astype(int)}
    assert got.shape == (len(cells), 3)
    for c in list(cells)[:50]:
        inside = np.all(np.floor(p / 0.005).astype(int) == c, axis=1)
        mean = p[inside].mean(axis=0)
        assert np.min(np.linalg.norm(got - mean, axis=1)) < 1e-12
    # Shifting the points' bounds (one far point added) moves no voxel: the same means, plus that point.
    more = voxel_means(np.vstack([p, [[0.0, -0.3, 0.6]]]), 0.005)
    assert {tuple(r) for r in got} <= {tuple(r) for r in more}


def test_a_corner_drag_keeps_the_samples_of_the_overlap(lamp: Lamp) -> None:
    """Two regions 7 mm apart share their samples bit for bit away from their borders.

    So the shadow model's per-point rows are made once; Open3D's voxel filter, fixed to the cloud's bounds,
    shared none.
    """
    rng = np.random.default_rng(3)
    cloud = _table() + rng.normal(0.0, 0.0015, size=(_table().shape[0], 3))
    a = surface_samples_on_cloud(cloud, _region(), viewpoint_m=VIEW_M)
    shifted = make_region([[-0.243, -0.25, TABLE_Z_M], [0.257, -0.25, TABLE_Z_M], [0.257, 0.25, TABLE_Z_M],
                           [-0.243, 0.25, TABLE_Z_M]])  # fmt: skip
    b = surface_samples_on_cloud(cloud, shifted, viewpoint_m=VIEW_M)
    inner = lambda s: s.points_m[np.all(np.abs(s.points_m[:, :2]) < 0.2, axis=1)]  # noqa: E731
    ka, kb = {r.tobytes() for r in inner(a)}, {r.tobytes() for r in inner(b)}
    assert len(ka) > 1000
    assert len(ka & kb) >= 0.99 * len(ka)


def test_preparing_the_occluder_changes_no_answer() -> None:
    """An occluder whose tables were made for the surface at once answers as one that made them chunk by chunk.

    The horizon's highest sector per row is kept in step as rows are merged in.
    """
    from app.world.mesh_occluder import MeshOccluder

    table = _table(half_m=0.3, step_m=0.02)
    xy = np.array([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
    square = np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]])
    v = np.vstack([np.column_stack([xy, np.full(4, TABLE_Z_M)]), np.column_stack([square, np.full(4, 0.82)])])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], dtype=np.int32)
    lamps = np.array([[x, 0.02, 1.05] for x in np.linspace(-0.3, 0.3, 9)])
    chunked, prepared = MeshOccluder(v, f), MeshOccluder(v, f)
    prepared.prepare(table)
    for part in np.array_split(np.arange(table.shape[0]), 5)[::-1]:  # rows arrive out of key order
        assert np.array_equal(chunked.visible(lamps, table[part]), prepared.visible(lamps, table[part]))
    assert np.array_equal(chunked.visible(lamps, table), prepared.visible(lamps, table))
    assert np.array_equal(prepared.visible(lamps, table), prepared.visible_exact(lamps, table))
    assert not prepared.visible(lamps, table).all()  # the raised square shadows part of the table
    for occ in (chunked, prepared):
        assert np.array_equal(occ._tops, occ._horizons.max(axis=1, initial=0.0))


def test_preparing_the_voxel_occluder_changes_no_answer() -> None:
    """The voxel occluder's horizons made for the surface at once answer as those made chunk by chunk."""
    table = _table(half_m=0.3, step_m=0.02)
    box = _faces((0.0, 0.0, 0.77), (0.1, 0.1, 0.1), "+z -x +x -y +y")
    model = VoxelModel.from_points(np.vstack([_table(), box]), resolution_m=0.01)
    lamps = np.array([[x, 0.02, 1.05] for x in np.linspace(-0.3, 0.3, 9)])
    chunked, prepared = VoxelOccluder(model), VoxelOccluder(model)
    prepared.prepare(table)
    for part in np.array_split(np.arange(table.shape[0]), 5)[::-1]:
        assert np.array_equal(chunked.visible(lamps, table[part]), prepared.visible(lamps, table[part]))
    assert not prepared.visible(lamps, table).all()  # the box shadows part of the table
