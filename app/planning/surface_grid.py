"""A regular grid of surface samples over a region, optionally dropped onto the real surface."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.dose.surface import SurfaceSamples
from app.exceptions import InputError
from app.planning.region import Region

FloatArray = npt.NDArray[np.float64]
SurfaceOffset = Callable[[FloatArray, FloatArray], FloatArray]
"""(points_m (N,3), direction (3,)) → distance [m] along direction to the real surface (NaN: none)."""


def region_grid(
    region: Region,
    *,
    cell_m: float = 0.005,
    margin_m: float = 0.0,
    surface_offset: SurfaceOffset | None = None,
) -> SurfaceSamples:
    """Cell centres over the region's bounding box (plus a margin), with the region's cells marked.

    Args:
        region: The region; the grid's axes are the plane frame's u (columns) and v (rows).
        cell_m: Cell size [m].
        margin_m: Extra border around the polygon's bounding box [m] (to see dose spill-over).
        surface_offset: When a world model exists, each cell is moved down the normal onto the real
            surface under it (distance from this function); cells with no surface under them stay on
            the plane.

    Returns:
        Samples in row-major order with ``grid_shape``, ``T_world_grid`` and ``inside`` set.
    """
    if not cell_m > 0:
        raise InputError(f"cell size must be > 0 m; got {cell_m}")
    u0, v0, u1, v1 = region.shape.bounds
    u0, v0, u1, v1 = u0 - margin_m, v0 - margin_m, u1 + margin_m, v1 + margin_m
    cols = max(1, int(np.ceil((u1 - u0) / cell_m)))
    rows = max(1, int(np.ceil((v1 - v0) / cell_m)))
    if rows * cols > 4_000_000:
        raise InputError(f"a {cell_m * 1000:.1f} mm grid over this region has {rows * cols} cells; use larger cells")
    # Centre the grid on the box so the border cells overhang evenly.
    u_start = 0.5 * (u0 + u1) - 0.5 * (cols - 1) * cell_m
    v_start = 0.5 * (v0 + v1) - 0.5 * (rows - 1) * cell_m
    uu, vv = np.meshgrid(u_start + cell_m * np.arange(cols), v_start + cell_m * np.arange(rows))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    points = region.plane.to_world(uv)
    normal = region.plane.normal
    if surface_offset is not None:
        drop = surface_offset(points, -normal)
        drop = np.where(np.isfinite(drop), drop, 0.0)
        points = points - drop[:, None] * normal
    T_world_grid = region.plane.T_world_plane.copy()
    T_world_grid[:3, 3] = region.plane.to_world(np.array([[u_start, v_start]]))[0]
    return SurfaceSamples(
        points_m=points,
        normals=np.broadcast_to(normal, points.shape),
        area_m2=np.full(points.shape[0], cell_m * cell_m),
        inside=region.contains_uv(uv),
        grid_shape=(rows, cols),
        T_world_grid=T_world_grid,
        cell_m=cell_m,
    )
