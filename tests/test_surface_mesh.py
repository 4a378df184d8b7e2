"""The real surface's dose drawn as a vertex-coloured mesh (issue 13): size per frame, rate, markers."""

from __future__ import annotations

import dataclasses
import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.io.dose_image import HeatmapStyle
from app.job.scene import load_scene
from app.planning.region import make_region
from app.planning.surface_samples_3d import surface_samples_on_cloud
from app.ui.surface_mesh import SurfaceDoseMesh, region_mesh
from app.world.surface_helpers import auto_corners


class _Scene:
    """Records what a viser scene would be sent."""

    def __init__(self) -> None:
        self.nodes: dict[str, object] = {}

    def add_mesh_trimesh(self, name: str, mesh: object) -> None:
        self.nodes[name] = mesh

    def add_point_cloud(self, name: str, points: np.ndarray, colors: object, point_size: float) -> None:
        self.nodes[name] = points

    def remove_by_name(self, name: str) -> None:
        self.nodes.pop(name, None)


@pytest.fixture(scope="module")
def table():
    """The demo's reconstructed mesh and the whole table's real-surface samples (objects included)."""
    scene = load_scene("demo")
    region = make_region(auto_corners(scene.cloud))
    samples = surface_samples_on_cloud(scene.cloud, region, viewpoint_m=scene.viewpoint_m)
    return scene.occluder, samples


def test_whole_table_mesh_frame_is_small_and_fast(table) -> None:
    """The whole demo table's coloured mesh: < 1 MB a frame and redrawn in < 0.4 s (≥ 2.5 Hz possible)."""
    occ, samples = table
    layer = SurfaceDoseMesh(SimpleNamespace(scene=_Scene()))  # type: ignore[arg-type]
    style = HeatmapStyle(required_dose_j_per_m2=79.7)
    dose = np.linspace(0, 160, samples.count)
    assert layer.show(occ.vertices_m, occ.triangles, samples, dose, style, force=True)
    times = []
    for k in range(3):
        t0 = time.perf_counter()
        layer.show(occ.vertices_m, occ.triangles, samples, dose + k, style, force=True)
        times.append(time.perf_counter() - t0)
    print(f"surface mesh frame: {layer.last_frame_bytes} B, {min(times) * 1e3:.0f} ms")
    assert 10_000 < layer.last_frame_bytes < 1_000_000
    assert min(times) < 0.4
    assert not layer.show(occ.vertices_m, occ.triangles, samples, dose, style)  # rate-limited right after


def test_failing_and_unreachable_points_are_marked(table) -> None:
    """Samples below D_req and samples unreachable by light each get a marker cloud; none when there are none."""
    occ, samples = table
    scene = _Scene()
    layer = SurfaceDoseMesh(SimpleNamespace(scene=scene))  # type: ignore[arg-type]
    style = HeatmapStyle(required_dose_j_per_m2=79.7)
    dose = np.full(samples.count, 100.0)
    dose[:5] = 10.0
    lost = np.zeros(samples.count, dtype=bool)
    lost[5:8] = True
    marked = dataclasses.replace(samples, unreachable=lost)
    layer.show(occ.vertices_m, occ.triangles, marked, dose, style, force=True)
    region = samples.region_mask
    assert len(scene.nodes["/dose/surface/below"]) == int(np.sum(region[:5]))  # type: ignore[arg-type]
    assert len(scene.nodes["/dose/surface/unreachable"]) == int(np.sum(region[5:8]))  # type: ignore[arg-type]
    layer.show(occ.vertices_m, occ.triangles, samples, np.full(samples.count, 100.0), style, force=True)
    assert "/dose/surface/below" not in scene.nodes
    assert "/dose/surface/unreachable" not in scene.nodes


def test_mesh_vertices_lie_on_the_samples(table) -> None:
    """Every vertex of the drawn mesh is within 2 cm of a real-surface sample (nothing beyond the region)."""
    occ, samples = table
    v, f, nearest = region_mesh(occ.vertices_m, occ.triangles, samples)
    used = np.unique(f)
    assert np.all(np.linalg.norm(v[used] - samples.points_m[nearest[used]], axis=1) < 0.02)
