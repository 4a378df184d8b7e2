"""The occluder of the dose model: which lamp positions see which surface points, by ray casting voxels."""

from __future__ import annotations

import threading
from typing import Literal

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.compiled import numba
from app.exceptions import InputError
from app.world.voxel_model import VoxelModel
from app.world.voxel_raycast import point_horizons, visible_pairs, walk_rays

FloatArray = npt.NDArray[np.float64]

_KEY_STEP_M = 1e-5
"""Points are recognised again by their coordinates rounded to this step [m]; the horizons are made to
hold for any point within it, so two points that share a key may share a horizon."""


def point_keys(points_m: FloatArray) -> npt.NDArray[np.int64]:
    """One int64 per point: its coordinates in 10 µm steps, 21 bits each (they wrap every 21 m)."""
    q = np.round(points_m / _KEY_STEP_M).astype(np.int64) & 0x1FFFFF
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


def find_keys(
    sorted_keys: npt.NDArray[np.int64], keys: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
    """(row of each key in ``sorted_keys``, whether it is there): the per-point tables' look-up."""
    idx = np.searchsorted(sorted_keys, keys)
    known = idx < sorted_keys.size
    known[known] = sorted_keys[idx[known]] == keys[known]
    return idx, known


class VoxelOccluder:
    """Shadow test against a :class:`VoxelModel` (the ``Occluder`` protocol of ``app.dose.irradiance``).

    A segment from a surface point to a lamp is blocked when it passes through an occupied voxel after
    it has risen ``self_clearance_m`` above the point along +z: the voxels a point itself lies in or
    next to (its own surface, with sensor noise) never shadow it. Exact per voxel; for speed, most pairs
    are accepted without walking the grid: each point gets a horizon (the steepest obstacle rise over
    distance in each of ``n_sectors`` azimuth sectors within ``reach_m``), computed on first sight and
    kept, and a lamp above the horizon in its sector sees the point. The remaining pairs (in or near a
    shadow, under overhangs, far lamps) are first tested against the voxel that last shadowed the point,
    then walked through the grid (or ray cast by Embree, see ``ray_caster``).
    """

    def __init__(
        self,
        model: VoxelModel,
        *,
        self_clearance_m: float | None = None,
        reach_m: float = 0.25,
        n_sectors: int = 64,
        ray_caster: Literal["embree", "grid"] = "grid",
    ) -> None:
        """Create the occluder.

        Args:
            model: The occupancy grid (world frame, +z up).
            self_clearance_m: Rise above a point below which occupancy is ignored [m]; 2.5 voxels by default.
            reach_m: Horizontal reach of the horizons [m]; lamps farther away always walk.
            n_sectors: Azimuth sectors of the horizons.
            ray_caster: "grid" (default): the pairs the horizons leave open are walked column by column in
                the compiled kernel, which remembers each point's last blocking voxel (shadows move little
                between lamp poses, so most shadowed pairs cost one slab test); "embree": they are ray cast
                in one batch against the voxels' faces (Open3D RaycastingScene, built on first use, ~0.2 s
                per 50 k voxels; the hit's voxel becomes the blocker) — faster per ray, about even overall.
        """
        c = 2.5 * model.resolution_m if self_clearance_m is None else float(self_clearance_m)
        if not (c >= 0 and reach_m > 0 and n_sectors >= 4):
            raise InputError(f"need self_clearance_m ≥ 0, reach_m > 0, n_sectors ≥ 4; got {c}, {reach_m}, {n_sectors}")
        self.model = model
        self.self_clearance_m = c
        self.reach_m = float(reach_m)
        self.n_sectors = int(n_sectors)
        if ray_caster not in ("embree", "grid"):
            raise InputError(f"ray_caster must be 'embree' or 'grid'; got {ray_caster!r}")
        self.ray_caster = ray_caster
        self._top_z = model.top_z_m()
        self._keys = np.empty(0, dtype=np.int64)
        self._horizons = np.empty((0, self.n_sectors), dtype=np.float32)
        self._blockers = np.empty(0, dtype=np.int64)
        self._lock = threading.Lock()
        self._rays: o3d.t.geometry.RaycastingScene | None = None
        self._quad_voxel = np.empty(0, dtype=np.int64)

    def _ray_scene(self) -> o3d.t.geometry.RaycastingScene:
        """Open3D's (Embree) scene of the voxels' boundary faces, built on the first walk."""
        with self._lock:
            if self._rays is None:
                vertices, faces, owners = self.model.boundary_mesh()
                scene = o3d.t.geometry.RaycastingScene()
                # open3d's stub of Tensor(np_array, dtype=None, device=None) drops the defaults: the call is right.
                scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(faces))  # pyright: ignore[reportCallIssue]
                self._rays = scene
                self._quad_voxel = owners
            return self._rays

    def _compute(self, points_m: FloatArray) -> npt.NDArray[np.float32]:
        m = self.model
        return point_horizons(
            self._top_z,
            m.origin_m,
            m.resolution_m,
            np.ascontiguousarray(points_m),
            self.n_sectors,
            self.reach_m,
            self.self_clearance_m,
            # Two points sharing a key lie within half a step per axis of each other.
            float(np.sqrt(3.0) * _KEY_STEP_M),
        )

    def _table(
        self, points_m: FloatArray
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """(rows, horizon table, blocker table) for the points, computing unseen points' rows.

        The three come from one consistent snapshot: another thread adding points re-sorts the tables
        into new arrays and never touches the ones handed out.
        """
        keys = point_keys(points_m)
        with self._lock:
            idx, known = find_keys(self._keys, keys)
            if not np.all(known):
                new_keys, first = np.unique(keys[~known], return_index=True)
                keys_all = np.concatenate([self._keys, new_keys])
                order = np.argsort(keys_all, kind="stable")
                fresh = self._compute(points_m[~known][first])
                self._keys = keys_all[order]
                self._horizons = np.concatenate([self._horizons, fresh])[order]
                self._blockers = np.concatenate([self._blockers, np.full(fresh.shape[0], -1, np.int64)])[order]
                idx = np.searchsorted(self._keys, keys)
            return idx, self._horizons, self._blockers

    def prepare(self, points_m: npt.ArrayLike) -> None:
        """Compute the horizons of all the points not seen yet in one batch (as ``MeshOccluder.prepare``)."""
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        if pts.shape[0]:
            self._table(pts)

    def horizons(self, points_m: FloatArray) -> npt.NDArray[np.float32]:
        """Each point's horizon (tan of the obstacle elevation) per azimuth sector, shape (K, n_sectors)."""
        rows, table, _ = self._table(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        return table[rows]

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
        rows, horizons, blockers = self._table(pts)
        m = self.model
        out, walk = visible_pairs(
            m.occupancy,
            self._top_z,
            m.origin_m,
            m.resolution_m,
            lamps,
            pts,
            horizons,
            rows,
            self.reach_m,
            self.self_clearance_m,
            self.ray_caster == "embree",
            blockers,
        )
        pair_m, pair_k = np.nonzero(walk)
        if pair_m.size:
            rays = walk_rays(lamps, pts, pair_m, pair_k, self.self_clearance_m)
            scene = self._ray_scene()
            # (open3d's stub of Tensor drops the dtype and device defaults, as in _ray_scene)
            hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=numba.get_num_threads())  # pyright: ignore[reportCallIssue]
            t_hit = hit["t_hit"].numpy()
            blocked = t_hit <= 1.0
            out[pair_m, pair_k] = ~blocked
            # Remember the voxel behind each point's hit: the next poses' rays mostly meet it again.
            quad = hit["primitive_ids"].numpy()[blocked].astype(np.int64) % self._quad_voxel.size
            blockers[rows[pair_k[blocked]]] = self._quad_voxel[quad]
        return out

    def visible_exact(self, lamp_positions_m: npt.ArrayLike, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Reference for :meth:`visible`: no horizon shortcut, every pair walked voxel column by column.

        An independent implementation of the same rule (a compiled grid walk instead of Embree on the
        voxels' faces); the two can differ only for rays grazing a voxel's edge or corner.
        """
        lamps = np.ascontiguousarray(np.asarray(lamp_positions_m, dtype=np.float64).reshape(-1, 3))
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        m = self.model
        out, _ = visible_pairs(
            m.occupancy,
            self._top_z,
            m.origin_m,
            m.resolution_m,
            lamps,
            pts,
            np.zeros((1, 0), dtype=np.float32),
            np.zeros(pts.shape[0], dtype=np.int64),
            self.reach_m,
            self.self_clearance_m,
            False,
            np.empty(0, dtype=np.int64),
        )
        return out
