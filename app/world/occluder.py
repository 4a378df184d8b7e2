"""The occluder of the dose model: which lamp positions see which surface points, by ray casting voxels."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError
from app.world.voxel_model import VoxelModel
from app.world.voxel_raycast import clear_cone_heights, visible_pairs

FloatArray = npt.NDArray[np.float64]

CONE_TAN_LEVELS = np.array([0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8])
"""tan of the half-angles (5.7° … 70.3°) of the empty upward cones precomputed per grid column."""


class VoxelOccluder:
    """Shadow test against a :class:`VoxelModel` (the ``Occluder`` protocol of ``app.dose.irradiance``).

    A segment from a surface point to a lamp is blocked when it passes through an occupied voxel after
    it has risen ``self_clearance_m`` above the point along +z: the voxels a point itself lies in or
    next to (its own surface, with sensor noise) never shadow it. For speed most pairs are accepted
    without a walk: each grid column keeps, per cone level, how high the occupied voxels within
    ``reach_m`` reach relative to the cone; a point whose upward cone is empty accepts any lamp inside
    it. Only the remaining pairs (near objects, under overhangs, far lamps) walk the voxels.
    """

    def __init__(self, model: VoxelModel, *, self_clearance_m: float | None = None, reach_m: float = 0.3) -> None:
        """Create the occluder.

        Args:
            model: The occupancy grid (world frame, +z up).
            self_clearance_m: Rise above a point below which occupancy is ignored [m]; 2.5 voxels by default.
            reach_m: Horizontal reach of the precomputed cones [m]; lamps farther away always walk.
        """
        res = model.resolution_m
        c = 2.5 * res if self_clearance_m is None else float(self_clearance_m)
        if not (c >= 0 and reach_m > 0):
            raise InputError(f"need self_clearance_m ≥ 0 and reach_m > 0; got {c}, {reach_m}")
        self.model = model
        self.self_clearance_m = c
        self.reach_m = float(reach_m)
        self._top_z = model.top_z_m()
        nx, ny = self._top_z.shape
        self._cone = np.full((nx, ny, CONE_TAN_LEVELS.size), np.nan)
        self._up = np.array([0.0, 0.0, 1.0])

    def _clear_tan(self, points_m: FloatArray) -> FloatArray:
        """The tangent of the widest precomputed empty cone above each point; −1 where none is empty."""
        m = self.model
        ij = np.floor((points_m[:, :2] - m.origin_m[:2]) / m.resolution_m).astype(np.int64)
        nx, ny = self._top_z.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        ijc = np.clip(ij, 0, [nx - 1, ny - 1])
        need = np.isnan(self._cone[ijc[:, 0], ijc[:, 1], 0]) & inside
        if np.any(need):
            cols = np.unique(ijc[need], axis=0)
            reach_cells = int(np.ceil(self.reach_m / m.resolution_m)) + 2
            self._cone[cols[:, 0], cols[:, 1]] = clear_cone_heights(
                self._top_z, m.resolution_m, cols, 1.0 / CONE_TAN_LEVELS, reach_cells, self.self_clearance_m
            )
        heights = self._cone[ijc[:, 0], ijc[:, 1]]  # (K, L), increasing with the level
        clear = heights <= points_m[:, 2:3]
        level = clear.sum(axis=1) - 1  # the clear levels form a prefix
        tan = np.where(level >= 0, CONE_TAN_LEVELS[np.maximum(level, 0)], -1.0)
        return np.where(inside, tan, -1.0)  # outside the grid's columns: always walk

    def visible(self, lamp_positions_m: npt.ArrayLike, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether the straight segment from each lamp position to each point is free.

        Args:
            lamp_positions_m: Shape (M, 3) [m], world frame.
            points_m: Shape (K, 3) [m], world frame.

        Returns:
            Shape (M, K): True where point k is lit by (not shadowed from) lamp position m.
        """
        lamps = np.ascontiguousarray(np.asarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3))
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        if pts.shape[0] == 0 or lamps.shape[0] == 0:
            return np.ones((lamps.shape[0], pts.shape[0]), dtype=bool)
        m = self.model
        return visible_pairs(
            m.occupancy,
            self._top_z,
            m.origin_m,
            m.resolution_m,
            lamps,
            pts,
            self._clear_tan(pts),
            self.reach_m,
            self._up,
            self.self_clearance_m,
        )

    def visible_exact(self, lamp_positions_m: npt.ArrayLike, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """:meth:`visible` with every pair walked (no cone shortcut): the reference the shortcut must match."""
        lamps = np.ascontiguousarray(np.asarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3))
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        m = self.model
        no_cone = np.full(pts.shape[0], -1.0)
        return visible_pairs(
            m.occupancy,
            self._top_z,
            m.origin_m,
            m.resolution_m,
            lamps,
            pts,
            no_cone,
            0.0,
            self._up,
            self.self_clearance_m,
        )
