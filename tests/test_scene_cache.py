"""Tests of app/job/scene_cache.py: keys by content, round trips, and a cached demo scan equal to a built one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.job import scene_cache


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A cache in a temporary directory."""
    monkeypatch.setenv(scene_cache.CACHE_DIR_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_key_changes_with_every_input() -> None:
    """The key depends on the kind, every array's bytes, dtype and shape, and on scalars."""
    a = np.arange(6.0)
    base = scene_cache.key_of("k", a, 1)
    assert scene_cache.key_of("k", a.copy(), 1) == base
    b = a.copy()
    b[3] += 1e-12
    assert scene_cache.key_of("k", b, 1) != base
    assert scene_cache.key_of("k", a.reshape(2, 3), 1) != base
    assert scene_cache.key_of("k", a.astype(np.float32), 1) != base
    assert scene_cache.key_of("k", a, 2) != base
    assert scene_cache.key_of("other", a, 1) != base


def test_store_then_load_round_trip(cache: Path) -> None:
    """Stored arrays come back equal; a missing key is None; nothing half-written is left."""
    arrays = {"x": np.random.default_rng(0).normal(size=(5, 3)), "s": np.array("world")}
    scene_cache.store("demo-key", arrays)
    got = scene_cache.load("demo-key")
    assert got is not None
    assert np.array_equal(got["x"], arrays["x"])
    assert str(got["s"]) == "world"
    assert scene_cache.load("absent") is None
    assert [p.name for p in cache.iterdir()] == ["demo-key.npz"]


def test_cache_can_be_turned_off(monkeypatch: pytest.MonkeyPatch) -> None:
    """UVBOT_CACHE_DIR=off: nothing is stored or found."""
    monkeypatch.setenv(scene_cache.CACHE_DIR_ENV, "off")
    assert scene_cache.cache_dir() is None
    scene_cache.store("k", {"x": np.zeros(1)})
    assert scene_cache.load("k") is None


def test_restore_table_refuses_other_forms() -> None:
    """A table of another form (dtype, width, unsorted keys) or into a used occluder is not restored."""

    class Occ:
        def __init__(self) -> None:
            self._keys = np.empty(0, np.int64)
            self._starts = np.empty((0, 6))
            self._horizons = np.empty((0, 4), np.float32)
            self._blockers = np.empty(0, np.int64)

    good = {"keys": np.array([1, 5], np.int64), "starts": np.ones((2, 6)), "horizons": np.ones((2, 4), np.float32)}
    occ = Occ()
    assert scene_cache.restore_table(occ, good)
    assert scene_cache.table_rows(occ) == 2
    assert np.array_equal(occ._blockers, [-1, -1])  # no blocker memory: as a fresh occluder
    assert not scene_cache.restore_table(occ, good)  # it holds rows already
    for bad in (
        {**good, "horizons": np.ones((2, 5), np.float32)},
        {**good, "starts": np.ones((2, 6), np.float32)},
        {**good, "keys": np.array([5, 1], np.int64)},
    ):
        assert not scene_cache.restore_table(Occ(), bad)
    assert not scene_cache.restore_table(object(), good)


def test_cached_demo_scan_equals_the_built_one(cache: Path) -> None:
    """The demo scene loaded from the cache has the same cloud, frames and camera as one built from scratch."""
    from app.job.scene import load_scene

    built = load_scene("demo")
    assert any(p.name.startswith("demo-scan-") for p in cache.iterdir())
    cached = load_scene("demo")
    assert np.array_equal(cached.cloud.points_m, built.cloud.points_m)
    assert (cached.cloud.frame, cached.cloud.source) == (built.cloud.frame, built.cloud.source)
    assert (cached.cloud.colors_rgb is None) == (built.cloud.colors_rgb is None)
    assert cached.depth_images_m is not None
    assert built.depth_images_m is not None
    assert all(np.array_equal(a, b) for a, b in zip(cached.depth_images_m, built.depth_images_m, strict=True))
    assert np.array_equal(cached.Ts_world_camera, built.Ts_world_camera)  # pyright: ignore[reportArgumentType]
    assert np.array_equal(cached.camera_K, built.camera_K)  # pyright: ignore[reportArgumentType]
    assert np.array_equal(cached.viewpoint_m, built.viewpoint_m)  # pyright: ignore[reportArgumentType]


def test_mesh_occluder_with_solid_voxels_round_trips(cache: Path) -> None:
    """An occluder built with a solid grid is described (the grid from its cropped parts) and rebuilt equal."""
    from app.world.mesh_occluder import MeshOccluder

    xy = np.array([[0.0, 0.0], [0.4, 0.0], [0.4, 0.4], [0.0, 0.4]])
    v = np.column_stack([xy, np.full(4, 0.7)])
    f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    solid = np.zeros((20, 20, 10), dtype=bool)
    solid[8:12, 8:12, 2:6] = True  # a block standing on the plane, inside a larger grid (cropped on build)
    occ = MeshOccluder(
        v, f, solid_voxels=(solid, np.array([0.0, 0.0, 0.7]), 0.02), viewpoint_m=np.array([0.2, 0.2, 1.5])
    )
    arrays = occluder_arrays_or_fail(occ)
    scene_cache.store("occ", arrays)
    loaded = scene_cache.load("occ")
    assert loaded is not None
    again = scene_cache.occluder_from_arrays(loaded)
    assert again is not None
    for name in ("_solid", "_solid_origin_m", "_solid_voxel_m", "solid_boxes_m", "vertices_m", "viewpoint_m"):
        assert np.array_equal(getattr(again, name), getattr(occ, name)), name
    assert np.array_equal(scene_cache._fingerprint(again), scene_cache._fingerprint(occ))


def occluder_arrays_or_fail(occ: object) -> dict:
    arrays = scene_cache.occluder_arrays(occ)  # type: ignore[arg-type]
    assert arrays is not None
    return arrays
