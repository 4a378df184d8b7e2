"""Corner editor: click on the cloud to drop corners, drag their handles, add/remove, draw the fitted polygon."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import shapely
import viser

from app.exceptions import UvAppError
from app.planning.region import Region, make_region

FloatArray = npt.NDArray[np.float64]

PICK_RADIUS_M = 0.015
"""A cloud point this close to the click ray (plus the angular slack below) is a hit [m]."""
PICK_SLACK_RAD = 0.006
"""Extra tolerance growing with distance along the ray (about a few pixels) [rad]."""
REGION_RGB = (40, 140, 255)


def pick_cloud_point(
    ray_origin: npt.ArrayLike, ray_direction: npt.ArrayLike, points_m: FloatArray, *, radius_m: float = PICK_RADIUS_M
) -> FloatArray | None:
    """The cloud point nearest the camera among those within the pick tolerance of a click ray, or None.

    Args:
        ray_origin: Camera position, shape (3,) [m], world frame.
        ray_direction: Ray through the clicked pixel, shape (3,).
        points_m: Cloud, shape (N, 3) [m].
        radius_m: Perpendicular tolerance at the camera [m].
    """
    o = np.asarray(ray_origin, dtype=np.float64)
    d = np.asarray(ray_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    rel = points_m - o
    t = rel @ d
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)
    hit = (t > 0) & (perp < radius_m + PICK_SLACK_RAD * t)
    if not np.any(hit):
        return None
    idx = np.flatnonzero(hit)
    # Nearest along the ray, but among points within 1 cm of the first surface favour the best-aligned one.
    t_first = t[idx].min()
    front = idx[t[idx] < t_first + 0.01]
    return np.asarray(points_m[front[np.argmin(perp[front])]], dtype=np.float64).copy()


def polygon_mesh(region: Region, *, lift_m: float = 0.003) -> tuple[FloatArray, np.ndarray]:
    """Triangles covering the region's polygon (constrained Delaunay, so concave outlines work), world frame."""
    tris = shapely.constrained_delaunay_triangles(region.shape)
    verts, faces = [], []
    for k, tri in enumerate(tris.geoms):
        uv = np.asarray(shapely.get_coordinates(tri))[:3]
        verts.append(np.column_stack([uv, np.full(3, lift_m)]))
        faces.append([3 * k, 3 * k + 1, 3 * k + 2])
    uvw = np.vstack(verts)
    return region.plane.to_world(uvw), np.asarray(faces, dtype=np.int64)


class RegionEditor:
    """Draws the corners as draggable handles and the fitted polygon; reports edits through callbacks."""

    def __init__(self, server: viser.ViserServer, cloud_points_m: FloatArray) -> None:
        """Prepare the editor (no corners yet)."""
        self.server = server
        self.cloud_points_m = np.asarray(cloud_points_m, dtype=np.float64)
        self._handles: list[viser.TransformControlsHandle] = []
        self._labels: list[viser.LabelHandle] = []
        self._poly_mesh: viser.MeshHandle | None = None
        self._poly_line: viser.LineSegmentsHandle | None = None
        self.on_corner_moved: Callable[[int, FloatArray], None] = lambda i, p: None
        """Set by the app: called with (corner index, new position (3,)) after a drag."""

    def render(self, corners_world_m: list[FloatArray]) -> tuple[Region | None, str]:
        """Show these corners and their fitted polygon; returns (region or None, a status line)."""
        with self.server.atomic():
            while len(self._handles) > len(corners_world_m):
                self._labels.pop().remove()  # the label is the handle's child: remove it first
                self._handles.pop().remove()
            for i, c in enumerate(corners_world_m):
                if i == len(self._handles):
                    self._handles.append(self._new_handle(i))
                    self._labels.append(self.server.scene.add_label(f"/corners/c{i}/label", f"{i + 1}"))
                self._handles[i].position = np.asarray(c, dtype=np.float64)
            return self._draw_region(corners_world_m)

    def _new_handle(self, i: int) -> viser.TransformControlsHandle:
        h = self.server.scene.add_transform_controls(
            f"/corners/c{i}", scale=0.08, disable_rotations=True, line_width=2.0
        )
        h.on_update(lambda _: self.on_corner_moved(i, np.asarray(h.position, dtype=np.float64)))
        return h

    def _clear_region(self) -> None:
        for node in (self._poly_mesh, self._poly_line):
            if node is not None:
                node.remove()
        self._poly_mesh = self._poly_line = None

    def _draw_region(self, corners: list[FloatArray]) -> tuple[Region | None, str]:
        self._clear_region()
        if len(corners) < 3:
            return None, f"{len(corners)} corner(s): click on the surface to add at least 3"
        try:
            region = make_region(np.asarray(corners))
        except UvAppError as exc:
            return None, f"corners not usable: {exc}"
        v, f = polygon_mesh(region)
        self._poly_mesh = self.server.scene.add_mesh_simple(
            "/region/polygon", v, f, color=REGION_RGB, opacity=0.3, side="double", cast_shadow=False
        )
        ring = region.plane.to_world(np.column_stack([region.polygon_uv_m, np.full(len(region.polygon_uv_m), 0.018)]))
        segs = np.stack([ring, np.roll(ring, -1, axis=0)], axis=1)
        self._poly_line = self.server.scene.add_line_segments(
            "/region/outline", segs, colors=REGION_RGB, thickness=3.0, thickness_units="screen"
        )
        return region, f"plane RMS {region.plane.rms_m * 1000:.1f} mm · area {region.area_m2:.3f} m²"
