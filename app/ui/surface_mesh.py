"""The real surface's dose as a vertex-coloured mesh (viser's trimesh/GLB route), with failing points marked.

The mesh is the occluder's reconstructed surface (the TSDF of the scan) cropped to the region and the
objects on it, thinned by vertex clustering; each vertex takes the dose of its nearest real-surface sample.
Samples below D_req (that a lamp can light) and samples unreachable by light are drawn as markers above it.
"""

from __future__ import annotations

import io
import time

import numpy as np
import numpy.typing as npt
import trimesh
import viser

from app.dose.surface import SurfaceSamples
from app.io.dose_image import UNDER_DOSE_RGB, HeatmapStyle, colormap_rgb

FloatArray = npt.NDArray[np.float64]

UNREACHABLE_MARKER_RGB = (40, 40, 40)
"""Markers of samples no lamp pose lights (dark grey); below-D_req markers use UNDER_DOSE_RGB."""


def region_mesh(
    vertices_m: FloatArray, triangles: npt.NDArray[np.int32], samples: SurfaceSamples, *, cluster_m: float = 0.01
) -> tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.int64]]:
    """The part of a surface mesh over the samples (their box grown by 2 cm), thinned to ``cluster_m`` vertices.

    Returns:
        Vertices (P, 3) [m], triangles (F, 3) and, per vertex, the index of its nearest sample.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]

    lo, hi = samples.points_m.min(axis=0) - 0.02, samples.points_m.max(axis=0) + 0.02
    keep_v = np.all((vertices_m >= lo) & (vertices_m <= hi), axis=1)
    keep_f = np.all(keep_v[triangles], axis=1)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices_m), o3d.utility.Vector3iVector(triangles[keep_f]))
    m.remove_unreferenced_vertices()
    m = m.simplify_vertex_clustering(voxel_size=cluster_m)
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.triangles, dtype=np.int32)
    # Only what lies near a sample: the mesh may reach past the region (floor behind the table's edge).
    dist, nearest = cKDTree(samples.points_m).query(v)
    near = dist < 2 * cluster_m
    f = f[np.all(near[f], axis=1)]
    return v, f, nearest.astype(np.int64)


def vertex_colors(
    dose_j_per_m2: npt.ArrayLike, nearest: npt.NDArray[np.int64], style: HeatmapStyle
) -> npt.NDArray[np.uint8]:
    """RGBA per vertex from its nearest sample's dose (the heat map's colour scale), shape (P, 4)."""
    d = np.asarray(dose_j_per_m2, dtype=np.float64)[nearest]
    rgb = colormap_rgb(d / style.scale_max_j_per_m2)
    return np.concatenate([rgb, np.full((rgb.shape[0], 1), 255, np.uint8)], axis=1)


def glb_bytes(mesh: trimesh.Trimesh) -> int:
    """Size of the mesh as the GLB viser sends [bytes]."""
    buf = io.BytesIO()
    mesh.export(buf, file_type="glb")
    return len(buf.getvalue())


class SurfaceDoseMesh:
    """The coloured mesh node and the marker clouds, redrawn at most ``max_rate_hz``."""

    def __init__(self, server: viser.ViserServer, *, name: str = "/dose/surface", max_rate_hz: float = 2.5) -> None:
        """An empty layer."""
        self.server = server
        self.name = name
        self.min_interval_s = 1.0 / max_rate_hz
        self._geometry: tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.int64]] | None = None
        self._key: tuple | None = None
        self._last_s = -np.inf
        self.frames = 0
        self.last_frame_bytes = 0
        self.last_frame_ms = 0.0

    def clear(self) -> None:
        """Remove the mesh and markers."""
        for n in (f"{self.name}/mesh", f"{self.name}/below", f"{self.name}/unreachable"):
            self.server.scene.remove_by_name(n)
        self._key = None

    def show(
        self,
        mesh_vertices_m: FloatArray,
        mesh_triangles: npt.NDArray[np.int32],
        samples: SurfaceSamples,
        dose_j_per_m2: npt.ArrayLike,
        style: HeatmapStyle,
        *,
        force: bool = False,
    ) -> bool:
        """Draw the dose on the mesh and mark failing and unreachable samples; False when skipped (rate limit)."""
        now = time.monotonic()
        if not force and now - self._last_s < self.min_interval_s:
            return False
        t0 = time.perf_counter()
        key = (id(samples), id(mesh_vertices_m))
        if self._key != key or self._geometry is None:
            self._geometry = region_mesh(mesh_vertices_m, mesh_triangles, samples)
        v, f, nearest = self._geometry
        d = np.asarray(dose_j_per_m2, dtype=np.float64).reshape(-1)
        mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=vertex_colors(d, nearest, style), process=False)
        self.last_frame_bytes = glb_bytes(mesh)
        self.server.scene.add_mesh_trimesh(f"{self.name}/mesh", mesh)
        region = samples.region_mask
        lost = samples.unreachable if samples.unreachable is not None else np.zeros_like(region)
        below = region & ~lost & (d < style.required_dose_j_per_m2)
        markers = (("below", below, UNDER_DOSE_RGB), ("unreachable", lost & region, UNREACHABLE_MARKER_RGB))
        for tag, mask, rgb in markers:
            pts = (samples.points_m[mask] + 0.004 * samples.normals[mask]).astype(np.float32)
            if pts.shape[0]:
                rgb_u8 = np.asarray(rgb, np.uint8)
                self.server.scene.add_point_cloud(f"{self.name}/{tag}", pts, rgb_u8, point_size=0.008)
            else:
                self.server.scene.remove_by_name(f"{self.name}/{tag}")
        self._key, self._last_s = key, now
        self.frames += 1
        self.last_frame_ms = 1000.0 * (time.perf_counter() - t0)
        return True
