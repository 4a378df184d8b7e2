"""Obstacles from the world model: boxes the arm and base avoid, and which floor is free for the base.

Pure functions of point arrays (world frame, z up, floor at z = 0), so that any world model can use them.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObstacleBox:
    """An axis-aligned box in the world frame (table, object): no base on it, no arm link through it."""

    center_m: FloatArray
    """Centre, shape (3,) [m]."""
    size_m: FloatArray
    """Edge lengths (x, y, z), shape (3,) [m]."""

    def __post_init__(self) -> None:
        c, s = np.asarray(self.center_m, float).reshape(3), np.asarray(self.size_m, float).reshape(3)
        if np.any(~(s > 0)):
            raise InputError(f"box size must be > 0 m; got {s}")
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "size_m", s)


def obstacle_boxes(points_m: FloatArray, polygon_world_m: FloatArray) -> list[ObstacleBox]:
    """Boxes the arm and base must avoid around a marked polygon: the supporting table and the objects on it.

    Args:
        points_m: The world model's points, shape (N, 3) [m], world frame (z up, floor at 0).
        polygon_world_m: The marked region's outline, shape (K, 3) [m].
    """
    p = np.asarray(points_m, dtype=np.float64)
    poly = np.asarray(polygon_world_m, dtype=np.float64)
    lo, hi = poly.min(axis=0)[:2] - 0.6, poly.max(axis=0)[:2] + 0.6
    near = p[(p[:, 0] > lo[0]) & (p[:, 0] < hi[0]) & (p[:, 1] > lo[1]) & (p[:, 1] < hi[1])]
    top_z = float(np.median(poly[:, 2]))
    surface = near[np.abs(near[:, 2] - top_z) < 0.03]
    boxes = []
    if len(surface):
        smin, smax = np.percentile(surface[:, :2], 0.5, axis=0), np.percentile(surface[:, :2], 99.5, axis=0)
        boxes.append(
            ObstacleBox(center_m=np.array([*(smin + smax) / 2, top_z / 2]), size_m=np.array([*(smax - smin), top_z]))
        )
        above = near[
            (near[:, 2] > top_z + 0.02)
            & (near[:, 2] < top_z + 0.6)
            & np.all(near[:, :2] >= smin, axis=1)
            & np.all(near[:, :2] <= smax, axis=1)
        ]
        if len(above) > 20:
            labels = _clusters(above)
            for lab in range(labels.max() + 1 if labels.size else 0):
                c = above[labels == lab]
                bmin, bmax = c.min(axis=0), c.max(axis=0)
                bmin[2] = top_z
                boxes.append(ObstacleBox(center_m=(bmin + bmax) / 2, size_m=np.maximum(bmax - bmin, 0.01)))
    return boxes


_CLUSTERS: OrderedDict[bytes, npt.NDArray[np.int32]] = OrderedDict()
"""The last few clusterings by the bytes' hash of the points clustered (a corner drag mostly keeps them)."""
_CLUSTERS_LOCK = threading.Lock()


def _clusters(points_m: FloatArray) -> npt.NDArray[np.int32]:
    """DBSCAN labels of the points (eps 3 cm, 10 points; −1 noise), remembered for the same points, bit for bit.

    Open3D's DBSCAN of the objects above the demo table takes 0.08–0.12 s; a plan after a corner drag clusters
    the very same points (the table's extent comes from all its points, not from the corners).
    """
    import hashlib

    import open3d as o3d

    a = np.ascontiguousarray(points_m, dtype=np.float64)
    key = hashlib.blake2b(f"{a.shape}".encode() + a.tobytes(), digest_size=20).digest()
    with _CLUSTERS_LOCK:
        if key in _CLUSTERS:
            _CLUSTERS.move_to_end(key)
            return _CLUSTERS[key]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a))
    labels = np.asarray(pc.cluster_dbscan(eps=0.03, min_points=10), dtype=np.int32)
    labels.setflags(write=False)
    with _CLUSTERS_LOCK:
        _CLUSTERS[key] = labels
        while len(_CLUSTERS) > 8:
            _CLUSTERS.popitem(last=False)
    return labels


def floor_free_from(
    points_m: FloatArray, *, z_from_m: float = 0.03, z_to_m: float = 1.9
) -> Callable[[float, float], bool]:
    """floor_free(x, y) for base placement: no world-model point between z_from and z_to within 5 cm of (x, y)."""
    from scipy.spatial import KDTree

    p = np.asarray(points_m, dtype=np.float64)
    p = p[(p[:, 2] > z_from_m) & (p[:, 2] < z_to_m)]
    if not len(p):
        return lambda x, y: True
    tree = KDTree(p[:, :2])
    return lambda x, y: not tree.query_ball_point([x, y], 0.05)
